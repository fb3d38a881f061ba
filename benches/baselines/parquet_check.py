#!/usr/bin/env python3
"""Check that a Parquet file and a CSV file hold the same table, bit for bit.

    parquet_check.py PARQUET CSV

Both must have the same column names in the same order, the same number of rows, every
column float64 (Parquet DOUBLE; the CSV parsed as float64), no NaN, and the same float64
bit patterns (so 0.0 and -0.0 differ). Prints one summary line; exit 0 when equal, 1 on a
mismatch, 2 when a file cannot be read.
"""
import sys

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq


def read_csv_f64(path):
    # Read the header first so that every column can be forced to float64 (pyarrow would
    # infer int64 for a column of integers such as "0,1,2").
    with open(path, 'rb') as f:
        header = f.readline()
    names = pacsv.read_csv(pa.py_buffer(header)).column_names
    opts = pacsv.ConvertOptions(column_types={n: pa.float64() for n in names},
                                strings_can_be_null=False)
    if len(set(names)) != len(names):
        raise ValueError('duplicate column names in %s' % path)
    return pacsv.read_csv(path, convert_options=opts)


def check(pq_path, csv_path):
    """Returns (ok, message)."""
    try:
        pt = pq.read_table(pq_path)
    except Exception as e:  # noqa: BLE001 (any reader error is a usage error here)
        print('parquet_check: cannot read %s: %s' % (pq_path, e), file=sys.stderr)
        sys.exit(2)
    try:
        ct = read_csv_f64(csv_path)
    except Exception as e:  # noqa: BLE001
        print('parquet_check: cannot read %s: %s' % (csv_path, e), file=sys.stderr)
        sys.exit(2)

    if pt.column_names != ct.column_names:
        return False, 'column names differ: parquet %s, csv %s' % (pt.column_names,
                                                                   ct.column_names)
    if pt.num_rows != ct.num_rows:
        return False, 'row counts differ: parquet %d, csv %d' % (pt.num_rows, ct.num_rows)
    for name in pt.column_names:
        col = pt[name]
        if col.type != pa.float64():
            return False, 'parquet column %r is %s, not double' % (name, col.type)
        if col.null_count or ct[name].null_count:
            return False, 'column %r has missing values (parquet %d, csv %d)' % (
                name, col.null_count, ct[name].null_count)
        a = col.to_numpy()
        b = ct[name].to_numpy()
        for label, x in (('parquet', a), ('csv', b)):
            if np.isnan(x).any():
                return False, 'column %r of the %s file has NaN (row %d)' % (
                    name, label, int(np.flatnonzero(np.isnan(x))[0]))
        diff = np.flatnonzero(a.view(np.uint64) != b.view(np.uint64))
        if diff.size:
            k = int(diff[0])
            return False, ('column %r differs in %d rows; first row %d: parquet %r, csv %r'
                           % (name, diff.size, k, float(a[k]), float(b[k])))
    return True, ('OK: %s and %s are equal: %d rows x %d float64 columns, bit for bit (%s)'
                  % (pq_path, csv_path, pt.num_rows, pt.num_columns,
                     ','.join(pt.column_names)))


def main(argv):
    if len(argv) != 3 or argv[1] in ('-h', '--help'):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    ok, msg = check(argv[1], argv[2])
    print(msg if ok else 'MISMATCH: ' + msg)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv))
