"""Runs SQL with DuckDB over a results dataset, the five tables registered as views of their
Parquet parts, for tests/query_cli.rs to compare with `disperse query --json`.

stdin: {"dir": DATASET, "queries": [SQL, ...]}
stdout: {"results": [[{column: value, ...}, ...], ...]}; infinite and NaN floats as null
(as arrow's JSON writer prints them).
"""
import json
import math
import os
import sys

import duckdb


def value(x):
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return None
    return x


def main():
    req = json.load(sys.stdin)
    root = req["dir"]
    con = duckdb.connect()
    for t in ["cases", "margins", "crossovers", "limit_cycles", "eigenvalues"]:
        con.execute(f"CREATE VIEW {t} AS SELECT * FROM read_parquet('{os.path.join(root, t)}/*.parquet')")
    results = []
    for q in req["queries"]:
        cur = con.execute(q)
        names = [d[0] for d in cur.description]
        results.append([{n: value(v) for n, v in zip(names, row)} for row in cur.fetchall()])
    json.dump({"results": results}, sys.stdout)


if __name__ == "__main__":
    main()
