//! Parquet as an output of `simulate` and `residuals` and an input of `residuals` and
//! `diagnose`, chosen by the `.parquet` extension: the same columns and values as CSV, bit
//! for bit, and a clear refusal of a file that is not a usable table.

mod common;

use common::{bgfdi, texts};
use std::path::{Path, PathBuf};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-parquet-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Run and require exit 0; stderr.
fn ok(args: &[&str]) -> String {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    assert_eq!(o.status.code(), Some(0), "bgfdi {args:?}:\n{out}\n{err}");
    err
}

/// Every column of a Parquet file, by name.
fn parquet(path: &Path) -> Vec<(String, Vec<f64>)> {
    let bytes = std::fs::read(path).unwrap();
    let all = bgfdi_sim::table::read_parquet(bytes.clone(), &[])
        .unwrap()
        .names;
    let wanted: Vec<&str> = all.iter().map(String::as_str).collect();
    let t = bgfdi_sim::table::read_parquet(bytes, &wanted).unwrap();
    all.into_iter()
        .zip(t.columns)
        .map(|(n, c)| (n, c.unwrap()))
        .collect()
}

/// Every column of a CSV file, by name (values parsed back).
fn csv(path: &Path) -> Vec<(String, Vec<f64>)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let names: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let mut cols = vec![Vec::new(); names.len()];
    for l in lines {
        for (k, v) in l.split(',').enumerate() {
            cols[k].push(v.parse::<f64>().unwrap());
        }
    }
    names.into_iter().zip(cols).collect()
}

fn same_bits(a: &[(String, Vec<f64>)], b: &[(String, Vec<f64>)]) {
    assert_eq!(
        a.iter().map(|c| &c.0).collect::<Vec<_>>(),
        b.iter().map(|c| &c.0).collect::<Vec<_>>()
    );
    for ((n, x), (_, y)) in a.iter().zip(b) {
        assert_eq!(x.len(), y.len(), "{n}");
        for (i, (u, v)) in x.iter().zip(y).enumerate() {
            assert_eq!(u.to_bits(), v.to_bits(), "{n}[{i}]: {u} vs {v}");
        }
    }
}

#[test]
fn simulate_and_residuals_write_parquet_with_the_columns_and_values_of_csv() {
    let d = dir("roundtrip");
    let (pq, cs) = (d.join("run.parquet"), d.join("run.csv"));
    for out in [&pq, &cs] {
        ok(&[
            "simulate",
            "models/ema.bg",
            "--fault",
            "jamming",
            "--noise",
            "0.01",
            "--seed",
            "4",
            "--t-end",
            "1.5",
            "--rate",
            "2000",
            "--out",
            s(out),
        ]);
    }
    let (p, c) = (parquet(&pq), csv(&cs));
    assert_eq!(p[0].0, "t");
    assert_eq!(p[0].1.len(), 3001);
    same_bits(&p, &c);
    // Residuals from either input, to either output: all four the same.
    let mut outs = Vec::new();
    for input in [&pq, &cs] {
        for ext in ["parquet", "csv"] {
            let out = d.join(format!(
                "r-{}.{ext}",
                input.extension().unwrap().to_str().unwrap()
            ));
            ok(&[
                "residuals",
                "models/ema.bg",
                "--measurements",
                s(input),
                "--out",
                s(&out),
            ]);
            outs.push(if ext == "parquet" {
                parquet(&out)
            } else {
                csv(&out)
            });
        }
    }
    assert_eq!(outs[0][1].0, "r_i_m");
    for o in &outs[1..] {
        same_bits(&outs[0], o);
    }
    // The diagnosis of the Parquet record is that of the CSV record.
    let diag = |m: &Path| {
        let o = bgfdi(&[
            "diagnose",
            "models/ema.bg",
            "--measurements",
            s(m),
            "--cal-runs",
            "4",
            "--format",
            "json",
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", texts(&o).1);
        texts(&o).0
    };
    let (a, b) = (diag(&pq), diag(&cs));
    assert_eq!(a, b);
    assert!(a.contains("R_fr"), "{a}");
}

#[test]
fn a_measurement_file_that_is_not_parquet_or_lacks_a_sensor_is_refused_naming_it() {
    let d = dir("refused");
    let good = d.join("run.parquet");
    ok(&[
        "simulate",
        "models/ema.bg",
        "--t-end",
        "0.5",
        "--rate",
        "2000",
        "--out",
        s(&good),
    ]);
    let bytes = std::fs::read(&good).unwrap();
    let cut = d.join("cut.parquet");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let text = d.join("text.parquet");
    std::fs::write(&text, "t,i_m\n0,1\n").unwrap();
    // Found by fuzzing: data that makes the parquet crate's decoder panic.
    let lying = common::root().join("tests/malformed/parquet/lying_page_encoding.parquet");
    let negative = common::root().join("tests/malformed/parquet/negative_column_start.parquet");
    for (file, says) in [
        (&cut, "not a readable Parquet file"),
        (&text, "not a readable Parquet file"),
        (
            &lying,
            "the Parquet decoder failed on this file's data (a damaged file)",
        ),
        (&negative, "placed outside the file"),
    ] {
        let out = d.join("r.csv");
        let o = bgfdi(&[
            "residuals",
            "models/ema.bg",
            "--measurements",
            s(file),
            "--out",
            s(&out),
        ]);
        let (_, err) = texts(&o);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(err.contains(s(file)) && err.contains(says), "{err}");
        assert!(
            !err.contains("panicked") && !err.contains("internal error"),
            "{err}"
        );
        assert!(!out.exists());
    }
    // A Parquet table of another model: its sensors are missing, named as for CSV.
    let other = d.join("tanks.parquet");
    ok(&[
        "simulate",
        "models/two_tank.bg",
        "--t-end",
        "0.5",
        "--rate",
        "2000",
        "--out",
        s(&other),
    ]);
    let o = bgfdi(&[
        "residuals",
        "models/ema.bg",
        "--measurements",
        s(&other),
        "--out",
        s(&d.join("x.csv")),
    ]);
    let (_, err) = texts(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("missing sensor column(s): i_m"), "{err}");
}
