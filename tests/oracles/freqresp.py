"""Frequency response of an exported state-space model, computed by python-control.

stdin: {"npz": path, "json": path, "w": [rad/s, ...]}
stdout: {"re": [k][p][m], "im": [k][p][m]} with output delays applied (row i times e^{-jw tau_i}),
plus "npz_equals_json": whether both export formats hold the same matrices and names.
"""
import json
import sys

import control as ct
import numpy as np

req = json.load(sys.stdin)
z = np.load(req["npz"])  # no pickle needed: plain float64 and unicode arrays
with open(req["json"]) as f:
    j = json.load(f)
same = all(np.array_equal(z[k], np.array(j[k], dtype=float).reshape(z[k].shape)) for k in "abcd")
same = same and all(list(z[k]) == j[k] for k in ("states", "inputs", "outputs"))
same = same and np.array_equal(z["output_delay_s"], np.array(j["output_delay_s"]))
sysm = ct.ss(z["a"], z["b"], z["c"], z["d"])
w = np.asarray(req["w"], dtype=float)
re, im = [], []
for wk in w:
    g = np.asarray(sysm(1j * wk)).reshape(len(z["outputs"]), len(z["inputs"]))
    g = g * np.exp(-1j * wk * z["output_delay_s"])[:, None]
    re.append(g.real.tolist())
    im.append(g.imag.tolist())
json.dump({"re": re, "im": im, "npz_equals_json": bool(same), "control": ct.__version__}, sys.stdout)
