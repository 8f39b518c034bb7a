"""Checks the numbers of a `disperse report` page against DuckDB queries on the same Parquet
files, for tests/report_cli.rs.

Every table cell of the page that carries a number has `data-k` (a stable key) and `data-v`
(the exact value: a round-trip decimal, `inf`, `-inf` or `null`). This script computes the
value of every key independently with SQL over `DIR/TABLE/*.parquet` (and the manifest for
what only the manifest says), then compares: each key on the page must have an oracle
value and equal it exactly (minima and maxima are stored doubles, counts are integers), and
each oracle key must be on the page.

stdin: {"dir": DATASET, "html": PAGE}
stdout: {"checked": N, "mismatches": [...], "missing": [...], "unexpected": [...]}
"""
import glob
import json
import math
import sys
from html.parser import HTMLParser

import duckdb

CONFIG_LOOPS = {
    "aero_only": ["roll_aero", "pitch_aero", "yaw_aero"],
    "rcs_only": ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs"],
    "blended": [
        "roll_rcs",
        "pitch_rcs",
        "yaw_rcs",
        "nz_rcs",
        "roll_aero",
        "pitch_aero",
        "yaw_aero",
    ],
}
RCS = ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs"]
WORST = 10
FAILURES = 20


class Cells(HTMLParser):
    def __init__(self):
        super().__init__()
        self.cells = {}
        self.duplicates = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "data-k" in a:
            k = a["data-k"]
            if k in self.cells:
                self.duplicates.append(k)
            self.cells[k] = a.get("data-v")


def parse_value(s):
    if s is None or s == "null":
        return None
    if s in ("inf", "-inf"):
        return float(s)
    if any(c in s for c in ".eE") or s in ("NaN",):
        return float(s)
    return int(s)


def main():
    req = json.load(sys.stdin)
    root = req["dir"]
    page = Cells()
    with open(req["html"], encoding="utf-8") as f:
        page.feed(f.read())
    got = {k: parse_value(v) for k, v in page.cells.items()}

    manifests = [json.load(open(p)) for p in sorted(glob.glob(f"{root}/manifest*.json"))]
    first = manifests[0]
    params = [p["path"] for p in first["parameters"]]
    con = duckdb.connect()
    cases = f"read_parquet('{root}/cases/*.parquet')"
    margins = f"read_parquet('{root}/margins/*.parquet')"
    cycles_files = glob.glob(f"{root}/limit_cycles/*.parquet")
    eigen = f"read_parquet('{root}/eigenvalues/*.parquet')"

    def one(sql, *args):
        return con.execute(sql, list(args)).fetchone()

    exp = {}
    exp["cases.total"] = first["cases_total"]
    exp["cases.listed"] = sum(p["cases"] for m in manifests for p in m["parts"])
    exp["shards"] = first["shard"]["count"]
    rows, ok = one(f"SELECT count(*), count(*) FILTER (WHERE status = 'ok') FROM {cases}")
    exp["cases.rows"], exp["cases.ok"], exp["cases.failed"] = rows, ok, rows - ok
    if rows - ok > 0:
        failed = con.execute(
            f"SELECT case_id FROM {cases} WHERE status <> 'ok' ORDER BY case_id LIMIT {FAILURES}"
        ).fetchall()
        for i, (k,) in enumerate(failed):
            exp[f"failed.{i}.case"] = k

    def extreme(table, column, agg, where="TRUE", value=None):
        """(extreme finite value, smallest case id holding it) of a column."""
        v = one(f"SELECT {agg}({column}) FROM {table} WHERE isfinite({column}) AND ({where})")[0]
        if v is None:
            return None, None
        k = one(f"SELECT min(case_id) FROM {table} WHERE {value or column} = ? AND ({where})", v)[0]
        return v, k

    for c in CONFIG_LOOPS:
        st, un, nu = one(
            f"SELECT count(*) FILTER (WHERE {c}_stable), count(*) FILTER (WHERE NOT {c}_stable), "
            f"count(*) FILTER (WHERE {c}_stable IS NULL) FROM {cases}"
        )
        exp[f"cfg.{c}.stable"], exp[f"cfg.{c}.unstable"], exp[f"cfg.{c}.null"] = st, un, nu
        exp[f"cfg.{c}.max_real.max"], exp[f"cfg.{c}.max_real.case"] = extreme(
            cases, f"{c}_max_real", "max"
        )
        exp[f"cfg.{c}.min_zeta.min"], exp[f"cfg.{c}.min_zeta.case"] = extreme(
            cases, f"{c}_min_zeta", "min"
        )

    for c, loops in CONFIG_LOOPS.items():
        for lp in loops:
            w = f"config = '{c}' AND loop = '{lp}'"
            b = f"m.{c}.{lp}"
            exp[f"{b}.rows"] = one(f"SELECT count(*) FROM {margins} WHERE {w}")[0]
            for col, agg in [
                ("pm_deg", "min"),
                ("gm_high_db", "min"),
                ("gm_low_db", "max"),
                ("dm_s", "min"),
                ("flex_gm_db", "min"),
            ]:
                v, k = extreme(margins, col, agg, w)
                exp[f"{b}.{col}.{agg}"], exp[f"{b}.{col}.case"] = v, k
            exp[f"{b}.pm_deg.null"] = one(
                f"SELECT count(*) FROM {margins} WHERE {w} AND (pm_deg IS NULL OR isnan(pm_deg))"
            )[0]
            exp[f"{b}.gm_high_db.inf"] = one(
                f"SELECT count(*) FROM {margins} WHERE {w} AND gm_high_db = 'inf'::DOUBLE"
            )[0]

    if cycles_files:
        lc = f"read_parquet('{root}/limit_cycles/*.parquet')"
        any_rows = one(f"SELECT count(*) FROM {lc}")[0] > 0
    else:
        any_rows = False
    if any_rows:
        for c in ["rcs_only", "blended"]:
            for lp in RCS:
                w = f"config = '{c}' AND loop = '{lp}'"
                b = f"lc.{c}.{lp}"
                r, p, s = one(
                    f"SELECT count(*), count(*) FILTER (WHERE predicted), "
                    f"count(*) FILTER (WHERE predicted AND stable_cycle) FROM {lc} WHERE {w}"
                )
                exp[f"{b}.rows"], exp[f"{b}.predicted"], exp[f"{b}.stable"] = r, p, s
                exp[f"{b}.amplitude.max"], exp[f"{b}.amplitude.case"] = extreme(
                    lc, "amplitude", "max", f"{w} AND predicted"
                )
                exp[f"{b}.df_gm.min"], exp[f"{b}.df_gm.case"] = extreme(
                    lc,
                    "abs(df_gain_margin_db)",
                    "min",
                    f"{w} AND NOT predicted",
                )
                exp[f"{b}.df_gm.inf"] = one(
                    f"SELECT count(*) FROM {lc} WHERE {w} AND NOT predicted "
                    f"AND isinf(df_gain_margin_db)"
                )[0]

    # Per-case worst margins over every loop and configuration.
    quoted = ", ".join(f'c."{p}"' for p in params)
    con.execute(
        f"""CREATE TEMP TABLE per_case AS
        SELECT c.case_id, c.status, {quoted},
               min(m.pm_deg) FILTER (WHERE isfinite(m.pm_deg)) AS wpm,
               min(m.gm_high_db) FILTER (WHERE isfinite(m.gm_high_db)) AS wgm,
               count(m.gm_high_db) FILTER (WHERE m.gm_high_db <> 'inf'::DOUBLE) AS gm_not_inf
        FROM {cases} AS c LEFT JOIN {margins} AS m USING (case_id)
        GROUP BY ALL"""
    )
    sel = ", ".join(f'"{p}"' for p in params)
    for name, key in [("pm", "wpm"), ("gm", "wgm")]:
        ranked = con.execute(
            f"SELECT case_id, wpm, wgm, {sel} FROM per_case WHERE status = 'ok' "
            f"AND {key} IS NOT NULL ORDER BY {key}, case_id LIMIT {WORST}"
        ).fetchall()
        for rank, row in enumerate(ranked):
            b = f"worst.{name}.{rank}"
            exp[f"{b}.case"], exp[f"{b}.pm"], exp[f"{b}.gm"] = row[0], row[1], row[2]
            for j, x in enumerate(row[3:]):
                exp[f"{b}.p{j}"] = x
    exp["cases.no_pm"] = one("SELECT count(*) FROM per_case WHERE status = 'ok' AND wpm IS NULL")[0]
    exp["cases.inf_gm"] = one(
        "SELECT count(*) FROM per_case WHERE status = 'ok' AND wgm IS NULL AND gm_not_inf = 0"
    )[0]

    for j, p in enumerate(first["parameters"]):
        exp[f"param.{j}.nominal"] = p["nominal"]
        lo, hi = one(f'SELECT min("{p["path"]}"), max("{p["path"]}") FROM {cases}')
        exp[f"param.{j}.min"], exp[f"param.{j}.max"] = lo, hi

    for c in CONFIG_LOOPS:
        w = f"config = '{c}'"
        r, n, out = one(
            f"SELECT count(*), count(*) FILTER (WHERE neutral), count(*) FILTER (WHERE NOT neutral "
            f"AND (re < -1e4 OR re > 1e2 OR im < 0 OR im > 1e4)) FROM {eigen} WHERE {w}"
        )
        exp[f"eig.{c}.rows"], exp[f"eig.{c}.neutral"], exp[f"eig.{c}.outside"] = r, n, out
        exp[f"eig.{c}.max_re"], exp[f"eig.{c}.max_re.case"] = extreme(
            eigen, "re", "max", f"{w} AND NOT neutral"
        )

    mismatches, missing, unexpected = [], [], []
    for k, v in exp.items():
        if k not in got:
            missing.append(k)
            continue
        g = got[k]
        same = (g is None and v is None) or (
            g is not None
            and v is not None
            and (float(g) == float(v) or (math.isnan(float(g)) and math.isnan(float(v))))
        )
        if not same:
            mismatches.append({"key": k, "page": g, "duckdb": v})
    for k in got:
        if k not in exp:
            unexpected.append(k)
    json.dump(
        {
            "checked": len(exp),
            "mismatches": mismatches,
            "missing": missing,
            "unexpected": unexpected,
            "duplicates": page.duplicates,
        },
        sys.stdout,
    )


if __name__ == "__main__":
    main()
