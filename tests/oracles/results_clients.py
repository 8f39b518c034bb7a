"""Reads a disperse results dataset with real clients (pyarrow, DuckDB) and reports what they
see, for tests/sweep_clients.rs to compare with the manifest and disperse's own summary.

stdin: {"dir": DATASET, "queries": [SQL, ...]}   (queries use the path 'disperse-results')
stdout: JSON with, per table, the pyarrow schema and row count; DuckDB's worst margins and
limit-cycle counts per (config, loop); and the rows each query returned.
"""
import json
import math
import sys

import duckdb
import pyarrow.dataset as ds
import pyarrow.parquet as pq


def num(x):
    if x is None:
        return None
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def column_chunks(files):
    """How each column chunk of the parts is stored: compression, whether it carries min/max
    statistics (where the column has a non-null value), and whether it is dictionary-encoded or
    byte-stream split."""
    chunks = []
    for path in files:
        meta = pq.ParquetFile(path).metadata
        for g in range(meta.num_row_groups):
            rg = meta.row_group(g)
            for c in range(rg.num_columns):
                col = rg.column(c)
                st = col.statistics
                nulls_only = st is not None and st.null_count == rg.num_rows
                chunks.append({
                    "column": col.path_in_schema,
                    "type": str(col.physical_type),
                    "compression": col.compression,
                    "min_max": bool(nulls_only or (st is not None and st.has_min_max)),
                    "dictionary": any("DICTIONARY" in e for e in col.encodings),
                    "byte_stream_split": "BYTE_STREAM_SPLIT" in col.encodings,
                })
    return chunks


def main():
    req = json.load(sys.stdin)
    root = req["dir"]
    out = {"tables": {}}
    for table in ["cases", "margins", "crossovers", "limit_cycles", "eigenvalues"]:
        d = ds.dataset(f"{root}/{table}", format="parquet")
        t = d.to_table()
        out["tables"][table] = {
            "columns": [f.name for f in d.schema],
            "types": [str(f.type) for f in d.schema],
            "rows": t.num_rows,
            "distinct_cases": len(set(t.column("case_id").to_pylist())),
            "chunks": column_chunks(d.files),
        }
    con = duckdb.connect()
    m = f"read_parquet('{root}/margins/*.parquet')"
    rows = con.execute(
        f"""SELECT config, loop, min(pm_deg), arg_min(case_id, pm_deg), min(gm_high_db),
                   max(gm_low_db), min(dm_s), min(flex_gm_db), count(*) FILTER (WHERE pm_deg IS NULL),
                   count(*) FILTER (WHERE isinf(gm_high_db))
            FROM {m} GROUP BY config, loop"""
    ).fetchall()
    out["margins"] = [
        {"config": r[0], "loop": r[1], "pm_deg": num(r[2]), "pm_case": r[3], "gm_high_db": num(r[4]),
         "gm_low_db": num(r[5]), "dm_s": num(r[6]), "flex_gm_db": num(r[7]), "no_gain_crossover": r[8],
         "infinite_gm_high": r[9]}
        for r in rows
    ]
    lc = f"read_parquet('{root}/limit_cycles/*.parquet')"
    rows = con.execute(
        f"""SELECT config, loop, count(*) FILTER (WHERE predicted),
                   count(*) FILTER (WHERE predicted AND stable_cycle), max(amplitude) FILTER (WHERE predicted)
            FROM {lc} GROUP BY config, loop"""
    ).fetchall()
    out["limit_cycles"] = [
        {"config": r[0], "loop": r[1], "predicted": r[2], "stable": r[3], "max_amplitude": num(r[4])}
        for r in rows
    ]
    out["failed"] = con.execute(
        f"SELECT count(*) FROM read_parquet('{root}/cases/*.parquet') WHERE status <> 'ok'"
    ).fetchone()[0]
    out["queries"] = []
    for q in req["queries"]:
        res = con.execute(q.replace("disperse-results", root)).fetchall()
        out["queries"].append([[num(v) for v in r] for r in res])
    json.dump(out, sys.stdout)


main()
