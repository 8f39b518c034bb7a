"""Discrete (z-domain) loop of an exported case, rebuilt independently of disperse.

stdin: {"json": path of `disperse export --domain z --what loop --format json`,
        "w_min": rad/s, "w_max": rad/s (clipped just below pi/T), "points": N}
stdout: {
  "dense":  [{"kind": "gain"|"phase", "freq_rad_s", "margin"}...]   # own scan + bisection
  "pc":     {"gm", "wpc", "pm", "wgc"}                              # python-control on the FRD
  "loop_rel_err": float    # exported discrete broken loop vs the rebuilt one, worst relative, w >= 0.1
  "loop_rel_err_low": float  # the same below 0.1 rad/s (dense solves near z = 1)
  "eig_z":  [[re, im]...]  # eigenvalues of the configuration's closed loop (exported loop closed)
}
What is rebuilt from the exported *continuous* parts only:
* plant: scipy.signal.cont2discrete(zoh) over T - f and f (tau = d T + f), combined in the
  frequency domain as P(z) = C (zI - Phi)^-1 (G0 z^-d + G1 z^-(d+1)) + D z^-(d+1 if f else d),
  then z^-N on the estimate rows;
* controller: the flex-filter states and the integrator states discretised *separately* with
  cont2discrete(bilinear) at their own steps (pre-warped / T) and cascaded;
* loop i with the configuration's other loops closed: the Schur complement of L = -K P.
Margins: gain crossover |L| = 1 (PM = 180 + arg L), phase crossover Im L = 0 with Re L < 0
(GM = -20 log10 |L|), each bisected; at pi/T, L is real and a negative L is a phase crossover.
"""
import json
import sys

import control as ct
import numpy as np
from scipy.signal import cont2discrete

req = json.load(sys.stdin)
ex = json.load(open(req["json"]))
T = ex["dt_s"]
tau = ex["input_delay_s"]
N = int(ex["estimate_delay_samples"])
loops = ["roll_rcs", "pitch_rcs", "yaw_rcs", "nz_rcs", "roll_aero", "pitch_aero", "yaw_aero"]
i_loop = loops.index(ex["loop"])
closed = [loops.index(n) for n in ex["closed_loops"]]

P = ex["continuous_plant"]
A, B, C, D = (np.array(P[k], dtype=float) for k in "abcd")
n = A.shape[0]
est_rows = P["estimated_rows"]
d = int(np.floor(tau / T))
f = tau - d * T
if f <= 1e-9 * T:
    f = 0.0
elif f >= T * (1 - 1e-9):
    d, f = d + 1, 0.0
if f > 0:
    Pa, Ga, _, _, _ = cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), T - f, method="zoh")
    Pb, Gb, _, _, _ = cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), f, method="zoh")
    Phi, G0, G1 = Pa @ Pb, Ga, Pa @ Gb
else:
    Phi, G0, _, _, _ = cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), T, method="zoh")
    G1 = np.zeros_like(G0)

K = ex["continuous_controller"]
KA, KB, KC, KD = (np.array(K[k], dtype=float) for k in "abcd")
h = np.array(K["tustin_steps_s"])
filt = np.array([s.startswith("flex_filter_") for s in K["states"]])
i1, i2 = np.where(filt)[0], np.where(~filt)[0]
assert np.all(KA[np.ix_(i1, i2)] == 0), "filters must not depend on the integrators"


def tustin(a, b, dt):
    k = a.shape[0]
    return cont2discrete((a, b, np.eye(k), np.zeros((k, b.shape[1]))), dt, method="bilinear")[:4]


nu_in = KB.shape[1]
if len(i1):
    assert np.allclose(h[i1], h[i1][0]) and np.allclose(h[i2], T)
    F = tustin(KA[np.ix_(i1, i1)], KB[i1], h[i1][0])
R = tustin(KA[np.ix_(i2, i2)], np.hstack([KA[np.ix_(i2, i1)], KB[i2]]), T)


def resp(sys, z):
    a, b, c, dd = sys
    return c @ np.linalg.solve(z * np.eye(a.shape[0]) - a, b) + dd


def controller(z):
    if len(i1):
        x1 = resp(F, z)                       # filter states' signals per input
    else:
        x1 = np.zeros((0, nu_in))
    x2 = resp(R, z) @ np.vstack([x1, np.eye(nu_in)])
    return KC[:, i1] @ x1 + KC[:, i2] @ x2 + KD


# Plant: modal evaluation of C (zI - Phi)^-1 [G0 G1], checked against direct solves.
lam, V = np.linalg.eig(Phi)
CV = C @ V
VG = np.linalg.solve(V, np.hstack([G0, G1]))


def plant_direct(z):
    return C @ np.linalg.solve(z * np.eye(n) - Phi, np.hstack([G0, G1]))


def plant(z, modal=True):
    m = (CV * (1.0 / (z - lam))[None, :]) @ VG if modal else plant_direct(z)
    m0, m1 = m[:, :G0.shape[1]], m[:, G0.shape[1]:]
    p = (m0 * z ** -d + m1 * z ** -(d + 1)) + D * z ** -(d + 1 if f > 0 else d)
    p[est_rows, :] *= z ** -N
    return p


others = [c for c in closed if c != i_loop]


def loop_of(z, modal=True):
    Lm = -controller(z) @ plant(z, modal)
    if not others:
        return Lm[i_loop, i_loop]
    S = others
    x = np.linalg.solve(np.eye(len(S)) + Lm[np.ix_(S, S)], Lm[S, i_loop])
    return Lm[i_loop, i_loop] - Lm[i_loop, S] @ x


zof = lambda w: np.exp(1j * w * T)
w_nyq = np.pi / T
w_top = min(req["w_max"], w_nyq * (1 - 1e-6))
w = np.logspace(np.log10(req["w_min"]), np.log10(w_top), int(req["points"]))
check = np.linspace(0, len(w) - 1, 25).astype(int)
modal_err = max(abs(loop_of(zof(w[k])) - loop_of(zof(w[k]), False)) / abs(loop_of(zof(w[k]), False)) for k in check)
modal = modal_err < 1e-8
L = np.array([loop_of(zof(x), modal) for x in w])
direct = lambda x: loop_of(zof(x), False)

# The exported discrete broken loop must have the rebuilt response.
Ae, Be, Ce, De = (np.array(ex[k], dtype=float) for k in "abcd")
ne = Ae.shape[0]
# Dense solves of zI - A lose digits as z -> 1 (integrators in series make it nearly singular,
# on both sides), so the tight comparison is made from 0.1 rad/s up and reported apart below.
rel, rel_low = 0.0, 0.0
for k in np.linspace(0, len(w) - 1, 60).astype(int):
    z = zof(w[k])
    le = (Ce @ np.linalg.solve(z * np.eye(ne) - Ae, Be) + De)[0, 0]
    lo = direct(w[k])
    e = abs(le - lo) / max(abs(lo), 1e-12)
    if w[k] >= 0.1:
        rel = max(rel, e)
    else:
        rel_low = max(rel_low, e)


def bisect(fn, a, b):
    fa = fn(a)
    for _ in range(200):
        m = np.sqrt(a * b)
        fm = fn(m)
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
if req["w_max"] >= w_top:
    ln = loop_of(-1.0 + 0j, False)
    if ln.real < 0:
        out.append({"kind": "phase", "freq_rad_s": w_nyq, "margin": -20 * np.log10(abs(ln.real))})

frd = ct.frd(L, w)
gm, pm, sm, wpc, wgc, wms = ct.stability_margins(frd, returnall=True)
pc = {"gm": [float(x) for x in np.atleast_1d(gm)], "wpc": [float(x) for x in np.atleast_1d(wpc)],
      "pm": [float(x) for x in np.atleast_1d(pm)], "wgc": [float(x) for x in np.atleast_1d(wgc)]}

# The configuration's closed loop: close the exported loop (injection = computed = -y).
Acl = Ae - Be @ np.linalg.solve(np.eye(1) + De, Ce)
ev = np.linalg.eigvals(Acl)
json.dump({"dense": out, "pc": pc, "loop_rel_err": float(rel), "loop_rel_err_low": float(rel_low), "modal": bool(modal),
           "eig_z": [[float(z.real), float(z.imag)] for z in ev], "states": int(ne)}, sys.stdout)
