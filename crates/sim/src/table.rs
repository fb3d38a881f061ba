//! Column tables (a time column and named signal columns): written as CSV, streamed row by
//! row into any writer with shortest round-trip number formatting (zmij), so that writing
//! needs no memory beyond the columns themselves and no per-number allocation; and written
//! and read as Parquet (the `parquet` crate's column API, without Arrow), with the same
//! column names: one `DOUBLE` column per name, `REQUIRED`, plain encoding, uncompressed.
//!
//! ```
//! let t = [0.0, 0.5];
//! let x = [1.0, 1e-7];
//! let mut out = Vec::new();
//! bgfdi_sim::table::write_csv(&mut out, &["x"], &t, &[&x]).unwrap();
//! assert_eq!(String::from_utf8(out).unwrap(), "t,x\n0.0,1.0\n0.5,1e-7\n");
//!
//! let mut pq = Vec::new();
//! bgfdi_sim::table::write_parquet(&mut pq, &["x"], &t, &[&x]).unwrap();
//! let back = bgfdi_sim::table::read_parquet(pq, &["t", "x"]).unwrap();
//! assert_eq!(back.names, ["t", "x"]);
//! assert_eq!(back.columns, [Some(t.to_vec()), Some(x.to_vec())]);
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
    check_shape(names, t, columns)?;
    let mut tw = CsvRows::new(w, names)?;
    feed_rows(t, columns, &mut |ti, row| tw.row(ti, &[row]))?;
    tw.finish()
}

/// Bytes of CSV text gathered before they are written: at least the 64 KiB buffer the CLI
/// writes files through, so that a chunk goes straight to the file without a second copy.
const CSV_CHUNK: usize = 64 * 1024;

/// A CSV table written row by row ([`write_csv`]'s format).
pub struct CsvRows<'w> {
    w: &'w mut dyn Write,
    buf: Vec<u8>,
    num: zmij::Buffer,
    width: usize,
}

impl<'w> CsvRows<'w> {
    /// Start a table with columns `t` and `names` (the header is written now).
    pub fn new(w: &'w mut dyn Write, names: &[&str]) -> io::Result<CsvRows<'w>> {
        let mut buf: Vec<u8> = Vec::with_capacity(CSV_CHUNK + 4096);
        buf.push(b't');
        for n in names {
            buf.push(b',');
            buf.extend_from_slice(n.as_bytes());
        }
        buf.push(b'\n');
        Ok(CsvRows {
            w,
            buf,
            num: zmij::Buffer::new(),
            width: names.len(),
        })
    }

    /// One row: `t`, then the values of `parts` in order (as many as there are names).
    pub fn row(&mut self, t: f64, parts: &[&[f64]]) -> io::Result<()> {
        row_width(self.width, parts)?;
        self.buf.extend_from_slice(self.num.format(t).as_bytes());
        for v in parts.iter().flat_map(|p| p.iter()) {
            self.buf.push(b',');
            self.buf.extend_from_slice(self.num.format(*v).as_bytes());
        }
        self.buf.push(b'\n');
        if self.buf.len() >= CSV_CHUNK {
            self.w.write_all(&self.buf)?;
            self.buf.clear();
        }
        Ok(())
    }

    /// Write what is buffered.
    pub fn finish(mut self) -> io::Result<()> {
        self.w.write_all(&self.buf)?;
        self.buf.clear();
        Ok(())
    }
}

/// Hand columns to a row writer one row at a time.
fn feed_rows(
    t: &[f64],
    columns: &[&[f64]],
    row_out: &mut dyn FnMut(f64, &[f64]) -> io::Result<()>,
) -> io::Result<()> {
    let mut row = vec![0.0; columns.len()];
    for (i, &ti) in t.iter().enumerate() {
        for (v, c) in row.iter_mut().zip(columns) {
            *v = c[i];
        }
        row_out(ti, &row)?;
    }
    Ok(())
}

/// Write `t` and `columns` in the format the file name `path` asks for ([`Rows::for_path`]:
/// Parquet for `.parquet`, CSV otherwise).
pub fn write_for_path(
    path: &std::path::Path,
    w: &mut (dyn Write + Send),
    names: &[&str],
    t: &[f64],
    columns: &[&[f64]],
) -> io::Result<()> {
    check_shape(names, t, columns)?;
    let mut rows = Rows::for_path(path, w, names)?;
    feed_rows(t, columns, &mut |ti, row| rows.row(ti, &[row]))?;
    rows.finish()
}

fn row_width(width: usize, parts: &[&[f64]]) -> io::Result<()> {
    let n: usize = parts.iter().map(|p| p.len()).sum();
    if n != width {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("a row of {n} values for a table of {width} columns after `t`"),
        ));
    }
    Ok(())
}

/// True when `path` names a Parquet file (extension `.parquet`, any case): the table
/// format is chosen by the extension, CSV otherwise.
pub fn is_parquet(path: &std::path::Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("parquet"))
}

/// Rows per Parquet row group: a group's values are held until it is written, so this
/// bounds the writer's memory (512 KiB per column).
pub const PARQUET_ROW_GROUP: usize = 1 << 16;

fn parquet_io(e: parquet::errors::ParquetError) -> io::Error {
    io::Error::other(format!("Parquet: {e}"))
}

/// Write `t` and `columns` as a Parquet file: columns `t` then `names`, each a `REQUIRED
/// DOUBLE`, in row groups of [`PARQUET_ROW_GROUP`] rows. Values are stored bit for bit.
pub fn write_parquet(
    w: &mut (dyn Write + Send),
    names: &[&str],
    t: &[f64],
    columns: &[&[f64]],
) -> io::Result<()> {
    check_shape(names, t, columns)?;
    let mut tw = ParquetRows::new(w, names)?;
    feed_rows(t, columns, &mut |ti, row| tw.row(ti, &[row]))?;
    tw.finish()
}

/// A Parquet table written row by row ([`write_parquet`]'s format): rows are gathered
/// into columns and written one row group at a time.
pub struct ParquetRows<'w> {
    fw: parquet::file::writer::SerializedFileWriter<&'w mut (dyn Write + Send)>,
    /// `t`, then one column per name: the rows of the group being gathered.
    cols: Vec<Vec<f64>>,
    groups: usize,
}

impl<'w> ParquetRows<'w> {
    /// Start a table with columns `t` and `names`.
    pub fn new(w: &'w mut (dyn Write + Send), names: &[&str]) -> io::Result<ParquetRows<'w>> {
        use parquet::basic::{Encoding, Repetition, Type as Physical};
        use parquet::file::properties::{EnabledStatistics, WriterProperties};
        use parquet::file::writer::SerializedFileWriter;
        use parquet::schema::types::Type;
        use std::sync::Arc;
        let mut fields = Vec::with_capacity(names.len() + 1);
        for n in std::iter::once(&"t").chain(names) {
            fields.push(Arc::new(
                Type::primitive_type_builder(n, Physical::DOUBLE)
                    .with_repetition(Repetition::REQUIRED)
                    .build()
                    .map_err(parquet_io)?,
            ));
        }
        let schema = Arc::new(
            Type::group_type_builder("bgfdi")
                .with_fields(fields)
                .build()
                .map_err(parquet_io)?,
        );
        let props = Arc::new(
            WriterProperties::builder()
                .set_created_by(format!("bgfdi {}", env!("CARGO_PKG_VERSION")))
                .set_dictionary_enabled(false)
                .set_encoding(Encoding::PLAIN)
                .set_statistics_enabled(EnabledStatistics::Chunk)
                .build(),
        );
        Ok(ParquetRows {
            fw: SerializedFileWriter::new(w, schema, props).map_err(parquet_io)?,
            cols: (0..=names.len())
                .map(|_| Vec::with_capacity(PARQUET_ROW_GROUP))
                .collect(),
            groups: 0,
        })
    }

    /// One row: `t`, then the values of `parts` in order (as many as there are names).
    pub fn row(&mut self, t: f64, parts: &[&[f64]]) -> io::Result<()> {
        row_width(self.cols.len() - 1, parts)?;
        self.cols[0].push(t);
        for (c, v) in self.cols[1..]
            .iter_mut()
            .zip(parts.iter().flat_map(|p| p.iter()))
        {
            c.push(*v);
        }
        if self.cols[0].len() >= PARQUET_ROW_GROUP {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> io::Result<()> {
        use parquet::data_type::DoubleType;
        let mut rg = self.fw.next_row_group().map_err(parquet_io)?;
        for col in &mut self.cols {
            let Some(mut cw) = rg.next_column().map_err(parquet_io)? else {
                return Err(io::Error::other("Parquet: fewer columns than the schema"));
            };
            cw.typed::<DoubleType>()
                .write_batch(col, None, None)
                .map_err(parquet_io)?;
            cw.close().map_err(parquet_io)?;
            col.clear();
        }
        rg.close().map_err(parquet_io)?;
        self.groups += 1;
        Ok(())
    }

    /// Write the last row group (also the only one of an empty table) and the footer.
    pub fn finish(mut self) -> io::Result<()> {
        if !self.cols[0].is_empty() || self.groups == 0 {
            self.flush()?;
        }
        self.fw.close().map_err(parquet_io)?;
        Ok(())
    }
}

/// A table written row by row in the format its file name asks for: Parquet for a
/// `.parquet` path ([`is_parquet`]), CSV otherwise.
pub enum Rows<'w> {
    Csv(CsvRows<'w>),
    Parquet(ParquetRows<'w>),
}

impl<'w> Rows<'w> {
    /// Start a table with columns `t` and `names` for the file `path` (only its extension
    /// is looked at).
    pub fn for_path(
        path: &std::path::Path,
        w: &'w mut (dyn Write + Send),
        names: &[&str],
    ) -> io::Result<Rows<'w>> {
        Ok(if is_parquet(path) {
            Rows::Parquet(ParquetRows::new(w, names)?)
        } else {
            Rows::Csv(CsvRows::new(w, names)?)
        })
    }

    /// One row: `t`, then the values of `parts` in order.
    pub fn row(&mut self, t: f64, parts: &[&[f64]]) -> io::Result<()> {
        match self {
            Rows::Csv(r) => r.row(t, parts),
            Rows::Parquet(r) => r.row(t, parts),
        }
    }

    /// Write what is buffered (and Parquet's footer).
    pub fn finish(self) -> io::Result<()> {
        match self {
            Rows::Csv(r) => r.finish(),
            Rows::Parquet(r) => r.finish(),
        }
    }
}

/// The columns of a Parquet table that were asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct ParquetTable {
    /// Every column of the file, in file order (nested fields as `a.b`).
    pub names: Vec<String>,
    /// For each name asked for, its values (`None` where the file has no such column).
    pub columns: Vec<Option<Vec<f64>>>,
}

/// Why a Parquet table could not be read; `column` and `row` (1-based over the data rows)
/// locate it where they apply.
#[derive(Clone, Debug, PartialEq)]
pub struct ParquetError {
    pub column: Option<String>,
    pub row: Option<usize>,
    pub message: String,
}

impl std::fmt::Display for ParquetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(c) = &self.column {
            write!(f, "column `{c}`: ")?;
        }
        if let Some(r) = self.row {
            write!(f, "row {r}: ")?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for ParquetError {}

impl miette::Diagnostic for ParquetError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::parquet"))
    }
}

thread_local! {
    static DECODING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// True while this thread is inside [`read_parquet`]. A panic there comes from the parquet
/// crate's decoders on a damaged file (fuzzing found index errors in its page decoders);
/// `read_parquet` turns it into an error, and a panic hook may stay quiet for it (the
/// `bgfdi` binary's does).
pub fn decoding_parquet() -> bool {
    DECODING.with(|d| d.get())
}

/// Read the columns `wanted` of a Parquet file (its bytes). A wanted column must be a
/// flat (not repeated), uncompressed, PLAIN-encoded `DOUBLE` or `FLOAT` column without
/// nulls (what [`write_parquet`] writes; with pyarrow, `compression=None,
/// use_dictionary=False`); other columns are not read, whatever their type. Errors name the
/// column and, for a null, its row. A damaged file is an error, never a panic: the
/// metadata is checked first, and a panic of the parquet crate's decoders on data that
/// lies about itself is caught and reported as an error.
pub fn read_parquet(bytes: Vec<u8>, wanted: &[&str]) -> Result<ParquetTable, ParquetError> {
    struct Reset(bool);
    impl Drop for Reset {
        fn drop(&mut self) {
            DECODING.with(|d| d.set(self.0));
        }
    }
    let _reset = Reset(DECODING.with(|d| d.replace(true)));
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_parquet_checked(bytes, wanted)
    })) {
        Ok(r) => r,
        Err(payload) => {
            let why = payload
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| payload.downcast_ref::<&str>().copied())
                .unwrap_or("no message");
            Err(ParquetError {
                column: None,
                row: None,
                message: format!(
                    "the Parquet decoder failed on this file's data (a damaged file): {why}"
                ),
            })
        }
    }
}

fn read_parquet_checked(bytes: Vec<u8>, wanted: &[&str]) -> Result<ParquetTable, ParquetError> {
    use parquet::basic::Type as Physical;
    use parquet::column::reader::ColumnReader;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let fail = |column: Option<&str>, row: Option<usize>, message: String| ParquetError {
        column: column.map(str::to_string),
        row,
        message,
    };
    // A file of N rows of doubles has at least 8 N bytes: no row count in its metadata
    // may reserve more than that.
    let most_rows = bytes.len() / 8 + 1;
    let file_len = bytes.len() as u64;
    let reader = SerializedFileReader::new(bytes::Bytes::from(bytes))
        .map_err(|e| fail(None, None, format!("not a readable Parquet file: {e}")))?;
    let meta = reader.metadata();
    let schema = meta.file_metadata().schema_descr();
    let names: Vec<String> = (0..schema.num_columns())
        .map(|i| schema.column(i).path().string())
        .collect();
    let mut index: Vec<Option<usize>> = Vec::with_capacity(wanted.len());
    for w in wanted {
        let found: Vec<usize> = (0..names.len()).filter(|&i| names[i] == *w).collect();
        if found.len() > 1 {
            return Err(fail(Some(w), None, "column named twice".into()));
        }
        if let Some(&i) = found.first() {
            let c = schema.column(i);
            if c.max_rep_level() > 0 {
                return Err(fail(
                    Some(w),
                    None,
                    "a repeated (list) column: bgfdi reads one number per row".into(),
                ));
            }
            if !matches!(c.physical_type(), Physical::DOUBLE | Physical::FLOAT) {
                return Err(fail(
                    Some(w),
                    None,
                    format!(
                        "stored as {}: bgfdi reads DOUBLE (or FLOAT) columns",
                        c.physical_type()
                    ),
                ));
            }
        }
        index.push(found.first().copied());
    }
    let n_rows = usize::try_from(meta.file_metadata().num_rows())
        .map_err(|_| fail(None, None, "a negative row count".into()))?;
    let mut columns: Vec<Option<Vec<f64>>> = index
        .iter()
        .map(|i| i.map(|_| Vec::with_capacity(n_rows.min(most_rows))))
        .collect();
    for g in 0..reader.num_row_groups() {
        let rg = reader
            .get_row_group(g)
            .map_err(|e| fail(None, None, format!("row group {g}: {e}")))?;
        let rows = usize::try_from(rg.metadata().num_rows())
            .map_err(|_| fail(None, None, format!("row group {g}: a negative row count")))?;
        for (k, i) in index.iter().enumerate() {
            let Some(i) = *i else { continue };
            let name = wanted[k];
            let out = columns[k]
                .as_mut()
                .expect("allocated for every found column");
            let before = out.len();
            let max_def = schema.column(i).max_def_level();
            // The parquet crate asserts (panics) on a negative offset or size in the
            // metadata: refuse a column chunk that does not lie within the file first.
            let chunk = rg.metadata().column(i);
            let start = chunk
                .dictionary_page_offset()
                .unwrap_or(chunk.data_page_offset());
            let size = chunk.compressed_size();
            let within = u64::try_from(start)
                .ok()
                .zip(u64::try_from(size).ok())
                .and_then(|(a, n)| a.checked_add(n))
                .is_some_and(|end| end <= file_len);
            if !within {
                return Err(fail(
                    Some(name),
                    None,
                    format!("row group {g}: the column's data is placed outside the file (offset {start}, size {size}): a damaged file"),
                ));
            }
            if chunk.compression() != parquet::basic::Compression::UNCOMPRESSED {
                return Err(fail(
                    Some(name),
                    None,
                    format!("compressed with {}: bgfdi reads uncompressed Parquet (as it writes; pyarrow: `compression=None`)", chunk.compression()),
                ));
            }
            use parquet::basic::Encoding;
            if let Some(e) = chunk
                .encodings()
                .find(|e| !matches!(e, Encoding::PLAIN | Encoding::RLE))
            {
                return Err(fail(
                    Some(name),
                    None,
                    format!("encoded with {e}: bgfdi reads PLAIN-encoded columns (as it writes; pyarrow: `use_dictionary=False`)"),
                ));
            }
            let cr = rg
                .get_column_reader(i)
                .map_err(|e| fail(Some(name), None, e.to_string()))?;
            let mut defs: Vec<i16> = Vec::new();
            let read_err = |e: parquet::errors::ParquetError| fail(Some(name), None, e.to_string());
            let (records, values) = match cr {
                ColumnReader::DoubleColumnReader(mut r) => {
                    // Appended to what the earlier row groups gave.
                    let (rec, vals, _) = r
                        .read_records(rows, (max_def > 0).then_some(&mut defs), None, out)
                        .map_err(read_err)?;
                    (rec, vals)
                }
                ColumnReader::FloatColumnReader(mut r) => {
                    let mut v: Vec<f32> = Vec::new();
                    let (rec, vals, _) = r
                        .read_records(rows, (max_def > 0).then_some(&mut defs), None, &mut v)
                        .map_err(read_err)?;
                    out.extend(v.iter().map(|&x| f64::from(x)));
                    (rec, vals)
                }
                _ => return Err(fail(Some(name), None, "not a floating-point column".into())),
            };
            if max_def > 0 {
                if let Some(j) = defs.iter().position(|&d| d < max_def) {
                    return Err(fail(
                        Some(name),
                        Some(before + j + 1),
                        "null (empty) value".into(),
                    ));
                }
            }
            if records != rows || values != rows || out.len() != before + rows {
                return Err(fail(
                    Some(name),
                    None,
                    format!("row group {g} says {rows} rows, the column has {values} values"),
                ));
            }
        }
    }
    Ok(ParquetTable { names, columns })
}

fn check_shape(names: &[&str], t: &[f64], columns: &[&[f64]]) -> io::Result<()> {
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
    Ok(())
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
    fn parquet_reads_back_bit_for_bit_across_row_groups() {
        let n = PARQUET_ROW_GROUP + 17;
        let t: Vec<f64> = (0..n).map(|k| k as f64 / 1e4).collect();
        let x: Vec<f64> = t.iter().map(|v| (v * 7.0).sin() * 1e-300).collect();
        let y: Vec<f64> = (0..n)
            .map(|k| if k % 2 == 0 { -0.0 } else { f64::MAX })
            .collect();
        let mut out = Vec::new();
        write_parquet(&mut out, &["x", "a.b"], &t, &[&x, &y]).unwrap();
        let back = read_parquet(out, &["a.b", "t", "missing", "x"]).unwrap();
        assert_eq!(back.names, ["t", "x", "a.b"]);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(back.columns[0].as_ref().unwrap()), bits(&y));
        assert_eq!(bits(back.columns[1].as_ref().unwrap()), bits(&t));
        assert_eq!(back.columns[2], None);
        assert_eq!(bits(back.columns[3].as_ref().unwrap()), bits(&x));
    }

    /// A file with an INT64 column `n` and an OPTIONAL DOUBLE column `x` with a null in
    /// row 2.
    fn odd_file() -> Vec<u8> {
        use parquet::basic::{Repetition, Type as Physical};
        use parquet::data_type::{DoubleType, Int64Type};
        use parquet::file::properties::WriterProperties;
        use parquet::file::writer::SerializedFileWriter;
        use parquet::schema::types::Type;
        use std::sync::Arc;
        let n = Type::primitive_type_builder("n", Physical::INT64)
            .with_repetition(Repetition::REQUIRED)
            .build()
            .unwrap();
        let x = Type::primitive_type_builder("x", Physical::DOUBLE)
            .with_repetition(Repetition::OPTIONAL)
            .build()
            .unwrap();
        let schema = Type::group_type_builder("s")
            .with_fields(vec![Arc::new(n), Arc::new(x)])
            .build()
            .unwrap();
        let mut out = Vec::new();
        let props = Arc::new(
            WriterProperties::builder()
                .set_dictionary_enabled(false)
                .set_encoding(parquet::basic::Encoding::PLAIN)
                .build(),
        );
        let mut w = SerializedFileWriter::new(&mut out, Arc::new(schema), props).unwrap();
        let mut rg = w.next_row_group().unwrap();
        let mut c = rg.next_column().unwrap().unwrap();
        c.typed::<Int64Type>()
            .write_batch(&[1, 2, 3], None, None)
            .unwrap();
        c.close().unwrap();
        let mut c = rg.next_column().unwrap().unwrap();
        c.typed::<DoubleType>()
            .write_batch(&[1.0, 3.0], Some(&[1, 0, 1]), None)
            .unwrap();
        c.close().unwrap();
        rg.close().unwrap();
        w.close().unwrap();
        out
    }

    #[test]
    fn a_dictionary_encoded_column_is_refused_by_name() {
        use parquet::basic::{Repetition, Type as Physical};
        use parquet::data_type::DoubleType;
        use parquet::file::properties::WriterProperties;
        use parquet::file::writer::SerializedFileWriter;
        use parquet::schema::types::Type;
        use std::sync::Arc;
        let t = Type::primitive_type_builder("t", Physical::DOUBLE)
            .with_repetition(Repetition::REQUIRED)
            .build()
            .unwrap();
        let schema = Type::group_type_builder("s")
            .with_fields(vec![Arc::new(t)])
            .build()
            .unwrap();
        let mut out = Vec::new();
        // The parquet crate's (and pyarrow's) default: dictionary encoding.
        let props = Arc::new(WriterProperties::builder().build());
        let mut w = SerializedFileWriter::new(&mut out, Arc::new(schema), props).unwrap();
        let mut rg = w.next_row_group().unwrap();
        let mut c = rg.next_column().unwrap().unwrap();
        c.typed::<DoubleType>()
            .write_batch(&[0.0, 1.0, 2.0], None, None)
            .unwrap();
        c.close().unwrap();
        rg.close().unwrap();
        w.close().unwrap();
        let e = read_parquet(out, &["t"]).unwrap_err();
        assert_eq!(e.column.as_deref(), Some("t"));
        assert!(
            e.message.contains("DICTIONARY") && e.message.contains("use_dictionary=False"),
            "{e}"
        );
    }

    #[test]
    fn columns_of_another_type_or_with_nulls_are_refused_by_name() {
        let f = odd_file();
        let e = read_parquet(f.clone(), &["n"]).unwrap_err();
        assert_eq!(e.column.as_deref(), Some("n"));
        assert!(e.message.contains("INT64"), "{e}");
        let e = read_parquet(f.clone(), &["x"]).unwrap_err();
        assert_eq!((e.column.as_deref(), e.row), (Some("x"), Some(2)), "{e}");
        assert!(e.message.contains("null"), "{e}");
        // Columns not asked for are not read, whatever their type.
        let t = read_parquet(f, &["t"]).unwrap();
        assert_eq!(t.names, ["n", "x"]);
        assert_eq!(t.columns, [None]);
    }

    #[test]
    fn bug_a_negative_column_offset_in_the_metadata_panicked_in_the_parquet_crate() {
        // Found by the parse_record fuzz target: "column start and length should not be
        // negative" (an assert in parquet's `byte_range`).
        let bytes =
            include_bytes!("../../../tests/malformed/parquet/negative_column_start.parquet");
        let e = read_parquet(bytes.to_vec(), &["t", "i_m", "omega_m", "v_r", "v_L"])
            .expect_err("a damaged file");
        assert!(e.message.contains("outside the file"), "{e}");
    }

    #[test]
    fn bug_a_page_that_lies_about_its_encoding_panicked_in_the_parquet_decoder() {
        // Found by the parse_record fuzz target: "index out of bounds: the len is 9 but the
        // index is 9" in parquet's byte-stream-split decoder, on a page whose header names
        // an encoding the column's metadata does not list.
        let bytes = include_bytes!("../../../tests/malformed/parquet/lying_page_encoding.parquet");
        let e = read_parquet(bytes.to_vec(), &["t", "i_m", "omega_m", "v_r", "v_L"])
            .expect_err("a damaged file");
        assert!(!decoding_parquet());
        assert!(e.message.contains("the Parquet decoder failed"), "{e}");
    }

    #[test]
    fn a_broken_parquet_file_is_an_error_not_a_panic() {
        let t = [0.0, 1.0, 2.0];
        let mut good = Vec::new();
        write_parquet(&mut good, &["x"], &t, &[&[1.0, 2.0, 3.0]]).unwrap();
        assert!(read_parquet(Vec::new(), &["t"]).is_err());
        assert!(read_parquet(b"t,x\n0,1\n".to_vec(), &["t"]).is_err());
        // Every truncation and a flipped byte at every offset: an error or a table, never a
        // panic.
        for cut in 0..good.len() {
            let _ = read_parquet(good[..cut].to_vec(), &["t", "x"]);
        }
        for at in 0..good.len() {
            let mut bad = good.clone();
            bad[at] ^= 0x5a;
            let _ = read_parquet(bad, &["t", "x"]);
        }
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
