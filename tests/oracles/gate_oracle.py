"""Recomputes `disperse gate` rules from the Parquet files with DuckDB, numpy and scipy, and
validates JUnit files against tests/oracles/junit.xsd, for tests/gate_cli.rs to compare.

stdin: {"dir": DATASET,
        "rules": [{"table": "margins"|"limit_cycles"|"cases", "column": NAME,
                   "configs": [...], "loops": [...], "null": NUMBER|"unavailable",
                   "magnitude": bool, "flag": bool,
                   "bound": {"min": x} | {"max": x} | {"expect": bool},
                   "statistic": "all"|"percentile"|"fraction"|"confidence",
                   "percentile": p, "fraction": f, "confidence": c}, ...],
        "junit": [PATH, ...]}
stdout: {"rules": [{"cases", "violating", "value", "confidence", "worst_case"}],
         "junit": [{"valid": bool, "error": str, "tests": n, "failures": n, "errors": n,
                    "testcases": n, "failure_elements": n, "error_elements": n}]}

Null meanings follow reports/SCHEMA.md and reports/GATE.md: the caller passes, per rule, the
number a null stands for or "unavailable".
"""
import json
import math
import os
import sys

import duckdb
import numpy as np
import scipy.stats
import xmlschema

HERE = os.path.dirname(os.path.abspath(__file__))


def listed_parts(root, table):
    parts = []
    for name in sorted(os.listdir(root)):
        if name == "manifest.json" or (name.startswith("manifest-shard-") and name.endswith(".json")):
            with open(os.path.join(root, name)) as f:
                m = json.load(f)
            for p in m["parts"]:
                for fl in p["files"]:
                    if fl["table"] == table:
                        parts.append(os.path.join(root, fl["path"]))
    return parts


def case_values(con, root, rule):
    """{case_id: [(value or None)]} over the rule's rows of analysed cases."""
    parts = listed_parts(root, rule["table"])
    if not parts:
        return {}
    files = "[" + ",".join(f"'{p}'" for p in parts) + "]"
    out = {}
    if rule["table"] == "cases":
        cols = ", ".join(f'"{c}_{rule["column"]}"' for c in rule["configs"])
        rows = con.execute(f"SELECT case_id, {cols} FROM read_parquet({files}) WHERE status = 'ok'").fetchall()
        for r in rows:
            out[r[0]] = list(r[1:])
    else:
        cfg = ",".join(f"'{c}'" for c in rule["configs"])
        lps = ",".join(f"'{l}'" for l in rule["loops"])
        rows = con.execute(
            f'SELECT case_id, "{rule["column"]}" FROM read_parquet({files}) '
            f"WHERE config IN ({cfg}) AND loop IN ({lps})"
        ).fetchall()
        for k, v in rows:
            out.setdefault(k, []).append(v)
    return out


def judge(rule, v):
    if v is None:
        if rule["null"] == "unavailable":
            return None
        v = rule["null"]
    if isinstance(v, bool):
        v = 1.0 if v else 0.0
    v = float(v)
    return abs(v) if rule["magnitude"] else v


def holds(bound, x):
    if "min" in bound:
        return x >= bound["min"]
    if "max" in bound:
        return x <= bound["max"]
    return (x != 0.0) == bound["expect"]


def evaluate(con, root, rule):
    per_case = case_values(con, root, rule)
    bound = rule["bound"]
    vals = {}
    unavailable = 0
    for k, vs in per_case.items():
        js = [judge(rule, v) for v in vs]
        if any(j is None for j in js):
            unavailable += 1
            continue
        if "min" in bound:
            vals[k] = min(js)
        elif "max" in bound:
            vals[k] = max(js)
        else:
            bad = [j for j in js if not holds(bound, j)]
            vals[k] = bad[0] if bad else js[0]
    n = len(vals)
    violating = sum(1 for x in vals.values() if not holds(bound, x))
    res = {"cases": len(per_case), "violating": violating, "unavailable": unavailable,
           "value": None, "confidence": None, "worst_case": None}
    if vals and "expect" not in bound:
        pick = min if "min" in bound else max
        worst = pick(vals.values())
        res["worst_case"] = min(k for k, x in vals.items() if x == worst)
    st = rule["statistic"]
    if st == "all":
        if rule["flag"]:
            res["value"] = float(violating)
        elif vals:
            res["value"] = (min if "min" in bound else max)(vals.values())
    elif st == "percentile":
        if vals:
            res["value"] = float(np.percentile(np.array(list(vals.values())), rule["percentile"]))
    else:
        res["value"] = (n - violating) / n if n else None
        if st == "confidence":
            # P(at most `violating` failures | n cases, failure probability 1 - f).
            res["confidence"] = 1.0 - float(scipy.stats.binom.cdf(violating, n, 1.0 - rule["fraction"]))
    for key in ("value", "confidence"):
        x = res[key]
        if isinstance(x, float) and math.isinf(x):
            res[key] = "+inf" if x > 0 else "-inf"
    return res


def check_junit(schema, path):
    out = {"valid": True, "error": ""}
    try:
        schema.validate(path)
    except Exception as e:  # xmlschema raises several error types
        out["valid"] = False
        out["error"] = str(e)[:2000]
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    suite = root.find("testsuite")
    out["tests"] = int(suite.get("tests"))
    out["failures"] = int(suite.get("failures"))
    out["errors"] = int(suite.get("errors"))
    out["testcases"] = len(suite.findall("testcase"))
    out["failure_elements"] = len(suite.findall("testcase/failure"))
    out["error_elements"] = len(suite.findall("testcase/error"))
    return out


def main():
    req = json.load(sys.stdin)
    con = duckdb.connect()
    out = {"rules": [evaluate(con, req["dir"], r) for r in req.get("rules", [])]}
    schema = xmlschema.XMLSchema(os.path.join(HERE, "junit.xsd"))
    out["junit"] = [check_junit(schema, p) for p in req.get("junit", [])]
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
