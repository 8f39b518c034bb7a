"""Runs SQL with DuckDB over a results dataset, the five tables registered as views of their
Parquet parts, for tests/query_cli.rs to compare with `disperse query --json` and `--csv`.

stdin: {"dir": DATASET, "queries": [SQL, ...]}
stdout: {"results": [{"columns": [NAME, ...],
                      "rows": [{NAME: value, ...}, ...],
                      "cells": [[value, ...], ...]}, ...]}
`rows` has infinite and NaN floats as null (as arrow's JSON writer prints them); `cells` keeps
them, as {"float": "inf" | "-inf" | "nan"}, to compare with the CSV output.
"""
import json
import math
import os
import sys

import duckdb


def json_value(x):
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return None
    return x


def cell(x):
    if isinstance(x, float) and math.isnan(x):
        return {"float": "nan"}
    if isinstance(x, float) and math.isinf(x):
        return {"float": "inf" if x > 0 else "-inf"}
    return x


def main():
    req = json.load(sys.stdin)
    root = req["dir"]
    con = duckdb.connect()
    for t in ["cases", "margins", "crossovers", "limit_cycles", "eigenvalues"]:
        glob = os.path.join(root, t, "*.parquet").replace("'", "''")
        con.execute(f"CREATE VIEW {t} AS SELECT * FROM read_parquet('{glob}')")
    results = []
    for q in req["queries"]:
        cur = con.execute(q)
        names = [d[0] for d in cur.description]
        rows = cur.fetchall()
        results.append(
            {
                "columns": names,
                "rows": [{n: json_value(v) for n, v in zip(names, row)} for row in rows],
                "cells": [[cell(v) for v in row] for row in rows],
            }
        )
    json.dump({"results": results}, sys.stdout)


if __name__ == "__main__":
    main()
