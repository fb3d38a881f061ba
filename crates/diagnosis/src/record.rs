//! Measurement records (CSV text, or Parquet): a `t` column and one column per sensor, as
//! written by `bgfdi simulate` or recorded on a test bench. Parsing is strict and every
//! problem names its row and column; both forms go through the same checks.
//!
//! Policies: missing sensor columns, non-numeric, empty, NaN or infinite cells, fewer than
//! three samples, non-increasing (duplicated or decreasing) time stamps, and sampling
//! intervals that vary by more than 1 % of the median interval are rejected; extra columns
//! (states, other signals) are ignored; a sample rate below the residual filter's minimum, or
//! above the maximum the residual filters support ([`crate::ResidualSettings::max_rate_hz`]),
//! is rejected. Irregular records are not resampled silently.

use std::fmt;

/// Largest magnitude accepted in a cell.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// A parsed record: uniform times and one column per sensor, in the model's sensor order.
#[derive(Clone, Debug)]
pub struct Record {
    pub t: Vec<f64>,
    pub y: Vec<Vec<f64>>,
    /// Sampling interval.
    pub h: f64,
}

/// A problem with a measurement file, located by row (1-based, the header is row 1) and
/// column name where it applies.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordError {
    pub row: Option<usize>,
    pub column: Option<String>,
    pub message: String,
    pub hint: String,
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.row, &self.column) {
            (Some(r), Some(c)) => write!(f, "row {r}, column `{c}`: ")?,
            (Some(r), None) => write!(f, "row {r}: ")?,
            (None, Some(c)) => write!(f, "column `{c}`: ")?,
            (None, None) => {}
        }
        write!(f, "{}\n  hint: {}", self.message, self.hint)
    }
}

impl std::error::Error for RecordError {}

impl miette::Diagnostic for RecordError {
    fn code<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        Some(Box::new("bgfdi::record"))
    }
}

fn err(
    row: Option<usize>,
    column: Option<&str>,
    message: impl Into<String>,
    hint: impl Into<String>,
) -> RecordError {
    RecordError {
        row,
        column: column.map(|c| c.to_string()),
        message: message.into(),
        hint: hint.into(),
    }
}

/// Parse CSV text into a record for the given sensors. `min_rate_hz` and `max_rate_hz` are
/// the smallest and largest sample rates the residual filters accept
/// ([`crate::ResidualSettings::min_rate_hz`], [`crate::ResidualSettings::max_rate_hz`]).
///
/// ```
/// let sensors = vec!["a".to_string()];
/// let r = bgfdi_diagnosis::parse_record("t,a\n0,1\n0.001,2\n0.002,3\n", &sensors, 100.0, 1e6)
///     .unwrap();
/// assert_eq!(r.y[0], vec![1.0, 2.0, 3.0]);
/// let e = bgfdi_diagnosis::parse_record("t,a\n0,1\n1e-9,2\n2e-9,3\n", &sensors, 100.0, 1e6)
///     .unwrap_err();
/// assert!(e.message.contains("above"));
/// ```
pub fn parse_record(
    text: &str,
    sensors: &[String],
    min_rate_hz: f64,
    max_rate_hz: f64,
) -> Result<Record, RecordError> {
    // A UTF-8 byte-order mark (spreadsheet exports) is not part of the header.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let Some((_, header)) = lines.next() else {
        return Err(err(
            None,
            None,
            "the file is empty",
            "a measurement file starts with a header `t,<sensor>,...`",
        ));
    };
    let cols: Vec<String> = header
        .split(',')
        .map(|c| c.trim().trim_matches('"').to_string())
        .collect();
    let (tcol, idx) = locate_columns(&cols, sensors)?;
    let mut t = Vec::new();
    let mut rows = Vec::new();
    let mut y = vec![Vec::new(); sensors.len()];
    for (ln, line) in lines {
        let row = ln + 1;
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != cols.len() {
            return Err(err(
                Some(row),
                None,
                format!(
                    "{} cells, the header has {} columns",
                    cells.len(),
                    cols.len()
                ),
                "every row needs one value per column",
            ));
        }
        let num = |c: usize| -> Result<f64, RecordError> {
            let s = cells[c].trim();
            if s.is_empty() {
                return Err(err(
                    Some(row),
                    Some(&cols[c]),
                    "empty cell",
                    "fill the gap, or cut the record before it",
                ));
            }
            let v: f64 = s.parse().map_err(|_| {
                err(
                    Some(row),
                    Some(&cols[c]),
                    format!("`{s}` is not a number"),
                    "cells are decimal numbers such as 0.0958 or 1e-3",
                )
            })?;
            check_value(v, Some(s), row, &cols[c])
        };
        let tv = num(tcol)?;
        check_time(tv, t.last().copied(), row)?;
        t.push(tv);
        rows.push(row);
        for (k, &c) in idx.iter().enumerate() {
            y[k].push(num(c)?);
        }
    }
    finish(t, y, &rows, min_rate_hz, max_rate_hz)
}

/// Parse a Parquet file (its bytes) into a record for the given sensors, with the same
/// rules as [`parse_record`]: a `t` column and one column per sensor, by name (extra
/// columns of any type are ignored), `DOUBLE` or `FLOAT`, no nulls. Rows are counted as in
/// the CSV form: row 1 is the header, row 2 the first sample.
///
/// ```
/// let sensors = vec!["a".to_string()];
/// let mut bytes = Vec::new();
/// let t = [0.0, 0.001, 0.002];
/// bgfdi_sim::table::write_parquet(&mut bytes, &["a"], &t, &[&[1.0, 2.0, 3.0]]).unwrap();
/// let r = bgfdi_diagnosis::parse_record_parquet(bytes, &sensors, 100.0, 1e6).unwrap();
/// assert_eq!(r.y[0], vec![1.0, 2.0, 3.0]);
/// ```
pub fn parse_record_parquet(
    bytes: Vec<u8>,
    sensors: &[String],
    min_rate_hz: f64,
    max_rate_hz: f64,
) -> Result<Record, RecordError> {
    let mut wanted: Vec<&str> = vec!["t"];
    wanted.extend(sensors.iter().map(String::as_str));
    let table = bgfdi_sim::table::read_parquet(bytes, &wanted).map_err(|e| {
        err(
            e.row.map(|r| r + 1),
            e.column.as_deref(),
            e.message,
            "a measurement table in Parquet has one DOUBLE column `t` (seconds) and one per sensor, without nulls (as bgfdi's own table writer writes)",
        )
    })?;
    let (_, _) = locate_columns(&table.names, sensors)?;
    let mut cols = table.columns.into_iter();
    let t_all = cols.next().flatten().expect("located above");
    let y_all: Vec<Vec<f64>> = cols.map(|c| c.expect("located above")).collect();
    let mut t = Vec::with_capacity(t_all.len());
    let mut rows = Vec::with_capacity(t_all.len());
    for (i, &tv) in t_all.iter().enumerate() {
        let row = i + 2;
        check_value(tv, None, row, "t")?;
        check_time(tv, t.last().copied(), row)?;
        for (k, c) in y_all.iter().enumerate() {
            check_value(c[i], None, row, &sensors[k])?;
        }
        t.push(tv);
        rows.push(row);
    }
    finish(t, y_all, &rows, min_rate_hz, max_rate_hz)
}

/// The `t` column and each sensor's column in a header: refuses a header without `t`,
/// with a column named twice, or missing a sensor.
fn locate_columns(cols: &[String], sensors: &[String]) -> Result<(usize, Vec<usize>), RecordError> {
    let Some(tcol) = cols.iter().position(|c| c == "t") else {
        return Err(err(
            Some(1),
            None,
            format!("no `t` column in the header ({})", cols.join(", ")),
            "the first line names the columns: `t` (seconds) and one column per sensor",
        ));
    };
    let mut seen = std::collections::HashSet::new();
    for c in cols {
        if !seen.insert(c) {
            return Err(err(
                Some(1),
                Some(c),
                "column named twice",
                "every column needs its own name",
            ));
        }
    }
    let mut idx = Vec::new();
    let missing: Vec<&str> = sensors
        .iter()
        .filter(|s| !cols.contains(s))
        .map(|s| s.as_str())
        .collect();
    if !missing.is_empty() {
        return Err(err(
            Some(1),
            Some(missing[0]),
            format!(
                "missing sensor column(s): {} (the header has: {})",
                missing.join(", "),
                cols.join(", ")
            ),
            "the file must have one column per sensor of the model, named after the sensor",
        ));
    }
    for s in sensors {
        idx.push(cols.iter().position(|c| c == s).expect("checked above"));
    }
    Ok((tcol, idx))
}

/// A sample value: finite and within [`MAX_MAGNITUDE`]; `text` is how the file wrote it
/// (for a binary file, the value is printed, only when it is refused).
fn check_value(v: f64, text: Option<&str>, row: usize, column: &str) -> Result<f64, RecordError> {
    if v.is_finite() && v.abs() <= MAX_MAGNITUDE {
        return Ok(v);
    }
    let text = text.map_or_else(|| v.to_string(), str::to_string);
    if !v.is_finite() {
        return Err(err(
            Some(row),
            Some(column),
            format!("{text} is not a finite number"),
            "remove or repair NaN and infinite samples",
        ));
    }
    if v.abs() > MAX_MAGNITUDE {
        return Err(err(
            Some(row),
            Some(column),
            format!("{text} is beyond the plausible range (|value| > {MAX_MAGNITUDE:e})"),
            "a sample this large is a recording error; the filters would overflow",
        ));
    }
    Ok(v)
}

/// A time stamp after `last`: strictly increasing.
fn check_time(tv: f64, last: Option<f64>, row: usize) -> Result<(), RecordError> {
    if let Some(last) = last {
        if tv <= last {
            let what = if tv == last {
                "duplicated"
            } else {
                "decreasing"
            };
            return Err(err(
                Some(row),
                Some("t"),
                format!("{what} time stamp {tv} after {last}"),
                "time stamps must increase strictly; sort the file and drop duplicate rows",
            ));
        }
    }
    Ok(())
}

/// The checks over the whole record: enough samples, uniform sampling, a rate the
/// residual filters support. `rows` gives each sample's row in the file.
fn finish(
    t: Vec<f64>,
    y: Vec<Vec<f64>>,
    rows: &[usize],
    min_rate_hz: f64,
    max_rate_hz: f64,
) -> Result<Record, RecordError> {
    if t.len() < 3 {
        return Err(err(
            None,
            None,
            format!("{} sample(s): too few for the residual filters", t.len()),
            "record at least a few filter time constants of data",
        ));
    }
    let mut dts: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    dts.sort_by(|a, b| a.total_cmp(b));
    let h = dts[dts.len() / 2];
    for (i, w) in t.windows(2).enumerate() {
        let dt = w[1] - w[0];
        if (dt - h).abs() > 0.01 * h {
            return Err(err(
                Some(rows[i + 1]),
                Some("t"),
                format!("irregular sampling: interval {dt:e} s where the median is {h:e} s (tolerance 1 %)"),
                "the residual filters need uniform sampling: resample the record at a fixed rate first",
            ));
        }
    }
    let rate = 1.0 / h;
    if rate < min_rate_hz * (1.0 - 1e-9) {
        return Err(err(
            None,
            Some("t"),
            format!("sample rate {rate:.1} Hz is below the {min_rate_hz:.1} Hz the residual filters need"),
            "record faster, or lower the residual filter's cut-off (filter_hz) to at most a twentieth of the sample rate",
        ));
    }
    if rate > max_rate_hz * (1.0 + 1e-9) {
        return Err(err(
            None,
            Some("t"),
            format!("sample rate {rate:.3e} Hz is above the {max_rate_hz:.3e} Hz the residual filters support (10^5 samples per filter period)"),
            "check the time column's unit (seconds), downsample the record, or raise the residual filter's cut-off (filter_hz)",
        ));
    }
    Ok(Record { t, y, h })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s() -> Vec<String> {
        vec!["a".into(), "b".into()]
    }

    #[test]
    fn parses_a_regular_record_and_ignores_extra_columns() {
        let r = parse_record(
            "t,a,x,b\n0,1,9,2\n0.001,1.5,9,2.5\n0.002,2,9,3\n",
            &s(),
            100.0,
            1e6,
        )
        .unwrap();
        assert_eq!(r.y[1], vec![2.0, 2.5, 3.0]);
        assert!((r.h - 1e-3).abs() < 1e-15);
    }

    #[test]
    fn each_bad_input_names_its_row_and_column() {
        let cases = [
            ("", None, None),
            ("t,a\n0,1\n", Some(1), Some("b")),
            ("t,a,b\n0,1,2\n0.001,x,2\n0.002,1,2\n", Some(3), Some("a")),
            ("t,a,b\n0,1,2\n0.001,NaN,2\n0.002,1,2\n", Some(3), Some("a")),
            ("t,a,b\n0,1,2\n0.001,,2\n0.002,1,2\n", Some(3), Some("a")),
            ("t,a,b\n0,1,2\n0,1,2\n0.002,1,2\n", Some(3), Some("t")),
            ("t,a,b\n0,1,2\n0.002,1,2\n0.001,1,2\n", Some(4), Some("t")),
            (
                "t,a,b\n0,1,2\n0.001,1,2\n0.003,1,2\n0.004,1,2\n",
                Some(4),
                Some("t"),
            ),
            ("t,a,b\n0,1,2\n", None, None),
        ];
        for (text, row, col) in cases {
            let e = parse_record(text, &s(), 100.0, 1e6).unwrap_err();
            assert_eq!(e.row, row, "{text:?}: {e}");
            assert_eq!(e.column.as_deref(), col, "{text:?}: {e}");
        }
        let e = parse_record("t,a,b\n0,1,2\n0.1,1,2\n0.2,1,2\n", &s(), 100.0, 1e6).unwrap_err();
        assert!(e.message.contains("below"), "{e}");
    }
}
