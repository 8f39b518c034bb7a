"""Oracle for the engine's CARE / LQR solver, built on scipy.linalg.solve_continuous_are.

Reads {"cases": [{"a": A, "b": B, "q": Q, "r": R}, ...]} (row-major nested lists) on stdin and
prints {"results": [{...}, ...]} with, per case:

* "x_scipy": SciPy's stabilising solution (Arnold-Laub: ordered QZ of the balanced extended
  Hamiltonian pencil) and "residual_scipy" its relative residual;
* "x": that solution refined by Newton-Kleinman steps whose Lyapunov equations are solved by
  SciPy's Bartels-Stewart solve_continuous_lyapunov (real Schur form), kept while they reduce
  the residual; "residual" its relative residual and "refinements" the steps kept. SciPy's
  answer carries no refinement, and on weakly controlled, badly scaled plants it is only
  accurate to about 1e-5; the refined X is accurate to the conditioning of the problem;
* "k" = R^-1 B' X and "poles_re"/"poles_im": numpy's eigenvalues of A - B K;

or {"error": message} when SciPy finds no solution.

The relative residual is ||A'X + XA - XGX + Q||_F / (||Q||_F + 2||A'X||_F + ||XGX||_F) with
G = B R^-1 B', XGX evaluated as F F' with F = X B L^-T, R = L L' (the engine's measure).
"""

import json
import sys

import numpy as np
import scipy.linalg


def residual(a, bh, q, x):
    atx = a.T @ x
    f = x @ bh
    xgx = f @ f.T
    res = atx + atx.T - xgx + q
    res = 0.5 * (res + res.T)
    scale = np.linalg.norm(q) + 2 * np.linalg.norm(atx) + np.linalg.norm(xgx)
    return res, (float(np.linalg.norm(res) / scale) if scale > 0 else 0.0)


def refine(a, bh, q, x, max_steps=10):
    res, rho = residual(a, bh, q, x)
    steps = 0
    for _ in range(max_steps):
        if rho == 0.0:
            break
        ac = a - bh @ (bh.T @ x)
        # Solves ac' D + D ac = -res (Bartels-Stewart).
        d = scipy.linalg.solve_continuous_lyapunov(ac.T, -res)
        xn = x + 0.5 * (d + d.T)
        res_n, rho_n = residual(a, bh, q, xn)
        if not rho_n < rho:
            break
        x, res, rho = xn, res_n, rho_n
        steps += 1
    return x, rho, steps


def solve(case):
    a = np.array(case["a"], dtype=float)
    n = a.shape[0]
    b = np.array(case["b"], dtype=float).reshape(n, -1)
    q = np.array(case["q"], dtype=float)
    r = np.array(case["r"], dtype=float).reshape(b.shape[1], b.shape[1])
    x_scipy = scipy.linalg.solve_continuous_are(a, b, q, r)
    x_scipy = 0.5 * (x_scipy + x_scipy.T)
    l = np.linalg.cholesky(0.5 * (r + r.T))
    bh = scipy.linalg.solve_triangular(l, b.T, lower=True).T
    _, rho_scipy = residual(a, bh, q, x_scipy)
    x, rho, steps = refine(a, bh, q, x_scipy)
    k = np.linalg.solve(r, b.T @ x)
    poles = np.linalg.eigvals(a - b @ k)
    return {
        "x_scipy": x_scipy.tolist(),
        "residual_scipy": rho_scipy,
        "x": x.tolist(),
        "residual": rho,
        "refinements": steps,
        "k": k.tolist(),
        "poles_re": poles.real.tolist(),
        "poles_im": poles.imag.tolist(),
    }


def solve_or_report(case):
    try:
        return solve(case)
    except (np.linalg.LinAlgError, ValueError) as e:
        return {"error": f"{type(e).__name__}: {e}"}


def main():
    request = json.load(sys.stdin)
    json.dump({"results": [solve_or_report(c) for c in request["cases"]]}, sys.stdout)


if __name__ == "__main__":
    main()
