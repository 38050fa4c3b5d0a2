"""Reads Parquet tables written by mogras with pyarrow and with DuckDB and checks each
against its published schema (schemas/<table>.json).

usage: check_tables.py TABLE.parquet=SCHEMA.json [...]
Exits non-zero, naming the file, on any mismatch.
"""
import json
import sys

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq


def arrow_type(t):
    if isinstance(t, dict):  # {"float32_vec": n}
        (name, n), = t.items()
        if name == "float32_vec":
            return pa.list_(pa.field("item", pa.float32(), nullable=False), n)
        raise ValueError(f"unknown column type {t}")
    return {
        "utf8": pa.string(),
        "bool": pa.bool_(),
        "int64": pa.int64(),
        "float32": pa.float32(),
        "float64": pa.float64(),
    }[t]


def check(table_path, schema_path):
    schema = json.load(open(schema_path))
    t = pq.read_table(table_path)
    names = [f["name"] for f in schema["fields"]]
    if t.schema.names != names:
        raise SystemExit(f"{table_path}: columns {t.schema.names} != schema {names} ({schema_path})")
    for f in schema["fields"]:
        got = t.schema.field(f["name"])
        want = arrow_type(f["type"])
        if not got.type.equals(want):
            raise SystemExit(f"{table_path}: column {f['name']} has type {got.type}, schema says {want}")
        if not f.get("nullable", False) and t.column(f["name"]).null_count:
            raise SystemExit(f"{table_path}: column {f['name']} has nulls but is not nullable")
    con = duckdb.connect()
    n = con.execute("SELECT count(*) FROM read_parquet(?)", [table_path]).fetchone()[0]
    if n != t.num_rows:
        raise SystemExit(f"{table_path}: DuckDB reads {n} rows, pyarrow {t.num_rows}")
    cols = [r[0] for r in con.execute("DESCRIBE SELECT * FROM read_parquet(?)", [table_path]).fetchall()]
    if cols != names:
        raise SystemExit(f"{table_path}: DuckDB columns {cols} != {names}")
    return t.num_rows


def main(args):
    if not args:
        raise SystemExit("usage: check_tables.py TABLE.parquet=SCHEMA.json [...]")
    total = 0
    for a in args:
        table, schema = a.split("=", 1)
        total += check(table, schema)
    print(f"checked {len(args)} tables, {total} rows, with pyarrow {pa.__version__} and duckdb {duckdb.__version__}")


if __name__ == "__main__":
    main(sys.argv[1:])
