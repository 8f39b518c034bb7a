"""The work of one `disperse` case analysis done with numpy / python-control, timed.

stdin: {"loops": [npz paths of the 14 broken loops], "closed": [npz paths of the 3 closed loops],
        "repeats": N}
stdout: {"seconds_per_case": float, "eig_seconds": float, "margin_seconds": float}
Per case: numpy eigvals of the three closed-loop A matrices, then for each loop its frequency
response on the source's grid (logspace(-3, 3.5, 8000), as in run.m) and stability_margins on it.
"""
import json
import sys
import time

import control as ct
import numpy as np

req = json.load(sys.stdin)
loops = [np.load(p) for p in req["loops"]]
closed = [np.load(p)["a"] for p in req["closed"]]
w = np.logspace(-3, 3.5, 8000)
systems = [ct.ss(z["a"], z["b"], z["c"], z["d"]) for z in loops]
best_eig = best_margin = float("inf")
for _ in range(int(req["repeats"])):
    t0 = time.perf_counter()
    for a in closed:
        np.linalg.eigvals(a)
    t1 = time.perf_counter()
    for s in systems:
        resp = ct.frequency_response(s, w)
        frd = ct.frd(resp.complex.reshape(-1), w)
        ct.stability_margins(frd, returnall=True)
    t2 = time.perf_counter()
    best_eig = min(best_eig, t1 - t0)
    best_margin = min(best_margin, t2 - t1)
json.dump({"seconds_per_case": best_eig + best_margin, "eig_seconds": best_eig, "margin_seconds": best_margin}, sys.stdout)
