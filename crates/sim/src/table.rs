//! Column tables (a time column and named signal columns) written as CSV, streamed row by
//! row into any writer with shortest round-trip number formatting (zmij), so that writing
//! needs no memory beyond the columns themselves and no per-number allocation.
//!
//! ```
//! let t = [0.0, 0.5];
//! let x = [1.0, 1e-7];
//! let mut out = Vec::new();
//! bgfdi_sim::table::write_csv(&mut out, &["x"], &t, &[&x]).unwrap();
//! assert_eq!(String::from_utf8(out).unwrap(), "t,x\n0.0,1.0\n0.5,1e-7\n");
//! ```

use std::io::{self, Write};

/// Write `t` and `columns` (one per name, each as long as `t`) as CSV: header
/// `t,<names>`, then one row per sample. Numbers print in shortest round-trip form
/// (`f64::from_str` reads back the same value); a non-finite value prints as `NaN`, `inf`
/// or `-inf` (callers that must not write one check first). Rows go through a buffer of
/// their own, so `w` need not be buffered.
pub fn write_csv(
    w: &mut dyn Write,
    names: &[&str],
    t: &[f64],
    columns: &[&[f64]],
) -> io::Result<()> {
    if names.len() != columns.len() || columns.iter().any(|c| c.len() != t.len()) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "a table of {} names and {} columns of lengths {:?} for {} times",
                names.len(),
                columns.len(),
                columns.iter().map(|c| c.len()).collect::<Vec<_>>(),
                t.len()
            ),
        ));
    }
    let mut row: Vec<u8> = Vec::with_capacity(64 * 1024);
    row.push(b't');
    for n in names {
        row.push(b',');
        row.extend_from_slice(n.as_bytes());
    }
    row.push(b'\n');
    let mut buf = zmij::Buffer::new();
    for (i, &ti) in t.iter().enumerate() {
        row.extend_from_slice(buf.format(ti).as_bytes());
        for c in columns {
            row.push(b',');
            row.extend_from_slice(buf.format(c[i]).as_bytes());
        }
        row.push(b'\n');
        if row.len() >= 60 * 1024 {
            w.write_all(&row)?;
            row.clear();
        }
    }
    w.write_all(&row)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_number_reads_back_bit_for_bit() {
        let vals = [
            0.0,
            -0.0,
            1.0,
            -1.5,
            0.1,
            1e-7,
            3.336932158076429e-5,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            -f64::MAX,
            123456789.0,
            1e21,
            1e22,
            std::f64::consts::PI,
        ];
        let t: Vec<f64> = (0..vals.len()).map(|k| k as f64 * 1e-4).collect();
        let mut out = Vec::new();
        write_csv(&mut out, &["v"], &t, &[&vals]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("t,v"));
        for (k, line) in lines.enumerate() {
            let (a, b) = line.split_once(',').unwrap();
            assert_eq!(
                a.parse::<f64>().unwrap().to_bits(),
                t[k].to_bits(),
                "{line}"
            );
            assert_eq!(
                b.parse::<f64>().unwrap().to_bits(),
                vals[k].to_bits(),
                "{line}"
            );
        }
    }

    #[test]
    fn a_table_whose_columns_do_not_fit_is_an_error_not_a_panic() {
        let mut out = Vec::new();
        let e = write_csv(&mut out, &["a", "b"], &[0.0, 1.0], &[&[1.0, 2.0], &[3.0]]).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(write_csv(&mut out, &["a"], &[0.0], &[]).is_err());
        assert!(out.is_empty());
    }

    #[test]
    fn long_tables_are_written_whole_through_the_row_buffer() {
        let n = 50_000;
        let t: Vec<f64> = (0..n).map(|k| k as f64 / 1e4).collect();
        let x: Vec<f64> = t.iter().map(|v| v.sin()).collect();
        let mut out = Vec::new();
        write_csv(&mut out, &["x"], &t, &[&x]).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!(text.lines().count(), n + 1);
        let last = text.lines().last().unwrap();
        assert_eq!(
            last,
            format!("{},{}", t[n - 1], x[n - 1]).replace("4.9999", "4.9999")
        );
    }
}
