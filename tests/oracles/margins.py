"""Crossovers and margins of an exported SISO broken loop, computed independently of disperse.

stdin: {"npz": path, "w_min": rad/s, "w_max": rad/s, "points": N}
stdout: {
  "dense":  [{"kind": "gain"|"phase", "freq_rad_s", "margin"}...]   # own scan + bisection
  "pc":     {"gm": [...], "wpc": [...], "pm": [...], "wgc": [...]}  # python-control stability_margins
  "modal_rel_err": float                                            # check of the fast evaluation
}
Gain crossover: |L| = 1, margin = PM = 180 + arg L (deg, wrapped to (-180, 180]).
Phase crossover: Im L = 0 with Re L < 0, margin = GM = -20 log10 |L| (dB).
The dense scan evaluates L on N log-spaced points through the eigen-decomposition of A, checked
against direct solves; each sign change is bisected with direct solves to 1e-12 relative.
"""
import json
import sys

import control as ct
import numpy as np

req = json.load(sys.stdin)
z = np.load(req["npz"])
A, B, C, D = (np.asarray(z[k], dtype=float) for k in "abcd")
n = A.shape[0]
I = np.eye(n)


def direct(w):
    return (C @ np.linalg.solve(1j * w * I - A, B) + D)[0, 0]


w = np.logspace(np.log10(req["w_min"]), np.log10(req["w_max"]), int(req["points"]))
lam, V = np.linalg.eig(A)
cb = (C @ V)[0]
bb = np.linalg.solve(V, B)[:, 0]
res = cb * bb
L = np.empty(len(w), dtype=complex)
for k0 in range(0, len(w), 2000):
    ws = w[k0:k0 + 2000]
    L[k0:k0 + 2000] = (res[:, None] / (1j * ws[None, :] - lam[:, None])).sum(axis=0) + D[0, 0]
check = np.linspace(0, len(w) - 1, 40).astype(int)
err = max(abs(L[k] - direct(w[k])) / max(abs(direct(w[k])), 1e-300) for k in check)
if err > 1e-7:  # ill-conditioned eigenvectors: evaluate everything directly
    L = np.array([direct(x) for x in w])


def bisect(f, a, b):
    fa = f(a)
    for _ in range(200):
        m = np.sqrt(a * b)
        fm = f(m)
        if (fm > 0) == (fa > 0):
            a, fa = m, fm
        else:
            b = m
        if b / a - 1 < 1e-13:
            break
    return np.sqrt(a * b)


out = []
g = np.abs(L) - 1
for k in range(len(w) - 1):
    if g[k] == 0 or (g[k] > 0) != (g[k + 1] > 0):
        wc = bisect(lambda x: abs(direct(x)) - 1, w[k], w[k + 1])
        lc = direct(wc)
        pm = 180.0 + np.degrees(np.angle(lc))
        pm = (pm + 180.0) % 360.0 - 180.0
        if pm <= -180.0:
            pm += 360.0
        out.append({"kind": "gain", "freq_rad_s": wc, "margin": pm})
    im0, im1 = L[k].imag, L[k + 1].imag
    if (im0 > 0) != (im1 > 0) and (L[k].real < 0 or L[k + 1].real < 0):
        wc = bisect(lambda x: direct(x).imag, w[k], w[k + 1])
        lc = direct(wc)
        if lc.real < 0 and abs(lc.imag) <= 1e-6 * abs(lc):
            out.append({"kind": "phase", "freq_rad_s": wc, "margin": -20 * np.log10(abs(lc))})

frd = ct.frd(L, w)
gm, pm, sm, wpc, wgc, wms = ct.stability_margins(frd, returnall=True)
pc = {"gm": [float(x) for x in np.atleast_1d(gm)], "wpc": [float(x) for x in np.atleast_1d(wpc)],
      "pm": [float(x) for x in np.atleast_1d(pm)], "wgc": [float(x) for x in np.atleast_1d(wgc)]}
json.dump({"dense": out, "pc": pc, "modal_rel_err": float(err), "states": n}, sys.stdout)
