"""python-control's describing_function on the same static nonlinearities disperse evaluates.

stdin: {"cases": [{"kind": "saturation"|"relay"|"deadzone-relay"|"hysteresis-relay", params..., "a": [...]}]}
stdout: {"results": [[[re, im], ...], ...]}
Saturation and hysteresis use python-control's own nonlinearity classes (which carry analytic
describing functions); the relay and dead-zone relay are plain functions, for which
python-control integrates numerically on a fixed grid (num_points, default 100).
"""
import json
import sys

import control as ct
import numpy as np

req = json.load(sys.stdin)
out = []
for c in req["cases"]:
    k = c["kind"]
    if k == "saturation":
        # y = k*x clipped at ±limit: saturation_nonlinearity(ub) is unit slope, scale the input.
        lim, gain = c["limit"], c["k"]
        f = lambda x, lim=lim, gain=gain: np.clip(gain * x, -lim, lim)
        vals = ct.describing_function(f, c["a"], num_points=c.get("num_points", 2000))
    elif k == "relay":
        m = c["M"]
        vals = ct.describing_function(lambda x: m * np.sign(x), c["a"], num_points=c.get("num_points", 2000))
    elif k == "deadzone-relay":
        m, d = c["M"], c["d"]
        vals = ct.describing_function(lambda x: m * np.sign(x) * (np.abs(x) > d), c["a"], num_points=c.get("num_points", 2000))
    elif k == "hysteresis-relay":
        # relay_hysteresis_nonlinearity(b, c): output ±b, switching at ±c; analytic DF.
        f = ct.relay_hysteresis_nonlinearity(c["M"], c["h"])
        vals = ct.describing_function(f, c["a"])
    else:
        raise SystemExit(f"unknown kind {k}")
    out.append([[float(np.real(v)), float(np.imag(v))] for v in np.atleast_1d(vals)])
json.dump({"results": out, "control": ct.__version__}, sys.stdout)
