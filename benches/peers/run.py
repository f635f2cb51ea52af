#!/usr/bin/env python3
"""eel beside JAX and CasADi on the same definitions (issue 19's table), in one run.

Usage (from the repository root, after `cargo build --release --bin eelc`):

    python3 benches/peers/run.py            # all cases, 50 repetitions
    python3 benches/peers/run.py --quick    # 10 repetitions
    python3 benches/peers/run.py --only rosen
    python3 benches/peers/run.py --pin 1    # every system on core 1 alone
    EELC=/path/to/eelc python3 benches/peers/run.py   # another build of eelc

The script writes each benchmark as a `.eel` model into a temporary directory and times
it with `eelc bench --json` (evaluation, and values + all derivatives of the objective),
then times the same function and its value and gradient (`--grad-only`: the gradient
alone, which a peer may compute without the value: CasADi's gradient function of a
linear function skips it, JAX folds it to a constant) in JAX (`jax.jit`, CPU) and
CasADi (SX for the scalar chains, MX for the vector cases) when those are installed
(`pip install "jax[cpu]" casadi`); a peer that is missing is skipped. Times are medians
in milliseconds; the last column is eel's gradient time over the best peer's. The
project's tests do not depend on this script or on the peers.

`--pin CPU` runs the whole comparison on that one core (this process, the eelc it starts
and the peers' thread pools, which are sized by the affinity): every system is then
measured single-threaded, and no process is moved between cores while it is timed. By
default every system may use every core: XLA spreads some loops over them, and eel's
elementwise kernels of more than 16384 elements split theirs over its thread pool
(Rosenbrock here; `eelc bench` warms up for 0.5 s first, as the pool's threads need a
moment to be spread over the cores).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EELC = os.environ.get("EELC") or os.path.join(ROOT, "target", "release", "eelc")

CHAIN = 100_000  # links of the scalar chain y <- sin(y) * 1.0000001 + 1e-9
ROSEN = 100_000  # Rosenbrock dimension
MLP = 500        # tanh network width
REC_N, REC_T = 10, 1000  # linear recurrence: states, steps
GRAD_ONLY = False  # --grad-only: the peers' gradient without the value


def eel_models():
    """name -> .eel source."""
    m = {}
    lines = ["design y0 = 0.5 in [-2, 2]", "let y1 = sin(y0) * 1.0000001 + 1e-9"]
    lines += [f"let y{k + 1} = sin(y{k}) * 1.0000001 + 1e-9" for k in range(1, CHAIN)]
    lines.append(f"minimize y{CHAIN}")
    m["chain (unrolled lets)"] = "\n".join(lines) + "\n"
    m["chain (scan)"] = (
        "design y0 = 0.5 in [-2, 2]\n"
        f"let c = scan k in range({CHAIN}) with y = y0 {{\n"
        "    next y = sin(y) * 1.0000001 + 1e-9\n"
        "}\n"
        "minimize c.y\n"
    )
    m["rosenbrock x^2"] = (
        f"design x[{ROSEN}] = 0.5 in [-5, 5]\n"
        "minimize sum(100 * (x[1:] - x[:-1]^2)^2 + (1 - x[:-1])^2)\n"
    )
    m["rosenbrock square()"] = (
        f"design x[{ROSEN}] = 0.5 in [-5, 5]\n"
        "minimize sum(100 * square(x[1:] - square(x[:-1])) + square(1 - x[:-1]))\n"
    )
    m["tanh MLP 500x500 (param weights)"] = (
        f"param W1[{MLP}, {MLP}] = 0.001\n"
        f"param W2[{MLP}, {MLP}] = 0.002\n"
        f"design x[{MLP}] = 0.5 in [-10, 10]\n"
        "minimize sum(tanh(matmul(W2, tanh(matmul(W1, x)))))\n"
    )
    a = [[(0.9 if i == j else 0.01 * ((i + 2 * j) % 5 - 2)) for j in range(REC_N)] for i in range(REC_N)]
    rows = ", ".join("[" + ", ".join(repr(v) for v in r) + "]" for r in a)
    lines = [f"param A[{REC_N}, {REC_N}] = [{rows}]", f"design x0[{REC_N}] = 0.1 in [-1, 1]"]
    lines += [f"let x{k + 1} = matmul(A, x{k}) + 0.01" for k in range(REC_T)]
    lines.append(f"minimize sum(x{REC_T})")
    m["10-state recurrence, 1000 steps (unrolled)"] = "\n".join(lines) + "\n"
    return m


def time_eel(path, reps):
    out = subprocess.run(
        [EELC, "bench", path, "--repeat", str(reps), "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    d = json.loads(out)
    return d["evaluation_seconds"] * 1e3, d["gradient_seconds"] * 1e3


def median_ms(f, reps):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def jax_cases():
    try:
        import jax
        import jax.numpy as jnp
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", True)

    def chain(y):
        # JAX's rolled loop (an unrolled 10^5-node jit takes minutes to compile).
        return jax.lax.fori_loop(0, CHAIN, lambda _, y: jnp.sin(y) * 1.0000001 + 1e-9, y)

    def rosen(x):
        return jnp.sum(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)

    w1 = jnp.full((MLP, MLP), 0.001)
    w2 = jnp.full((MLP, MLP), 0.002)

    def mlp(x):
        return jnp.sum(jnp.tanh(w2 @ jnp.tanh(w1 @ x)))

    a = jnp.array([[(0.9 if i == j else 0.01 * ((i + 2 * j) % 5 - 2)) for j in range(REC_N)] for i in range(REC_N)])

    def rec(x):
        # Unrolled, as eel's and CasADi's definitions are (a Python loop under `jit`).
        for _ in range(REC_T):
            x = a @ x + 0.01
        return jnp.sum(x)

    def case(f, x):
        g = jax.grad(f) if GRAD_ONLY else jax.value_and_grad(f)
        fj, gj = jax.jit(f), jax.jit(g)
        return (lambda: fj(x).block_until_ready(), lambda: jax.block_until_ready(gj(x)))

    return {
        "chain (unrolled lets)": case(chain, jnp.float64(0.5)),
        "chain (scan)": case(chain, jnp.float64(0.5)),
        "rosenbrock x^2": case(rosen, jnp.full(ROSEN, 0.5)),
        "rosenbrock square()": case(rosen, jnp.full(ROSEN, 0.5)),
        "tanh MLP 500x500 (param weights)": case(mlp, jnp.full(MLP, 0.5)),
        "10-state recurrence, 1000 steps (unrolled)": case(rec, jnp.full(REC_N, 0.1)),
    }


def casadi_cases():
    try:
        import casadi as ca
    except ImportError:
        return None
    import numpy as np

    def fn(sym, n, body):
        x = sym.sym("x", n)
        f = body(x)
        outs = [ca.gradient(f, x)] if GRAD_ONLY else [f, ca.gradient(f, x)]
        return ca.Function("f", [x], [f]), ca.Function("g", [x], outs)

    def chain(x):
        y = x[0]
        for _ in range(CHAIN):
            y = ca.sin(y) * 1.0000001 + 1e-9
        return y

    def rosen(x):
        return ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)

    w1 = ca.DM(np.full((MLP, MLP), 0.001))
    w2 = ca.DM(np.full((MLP, MLP), 0.002))

    def mlp(x):
        return ca.sum1(ca.tanh(ca.mtimes(w2, ca.tanh(ca.mtimes(w1, x)))))

    a = ca.DM([[(0.9 if i == j else 0.01 * ((i + 2 * j) % 5 - 2)) for j in range(REC_N)] for i in range(REC_N)])

    def rec(x):
        for _ in range(REC_T):
            x = ca.mtimes(a, x) + 0.01
        return ca.sum1(x)

    def case(sym, n, body, x0):
        f, g = fn(sym, n, body)
        x0 = np.asarray(x0, dtype=float)
        return (lambda: f(x0), lambda: g(x0))

    return {
        "chain (unrolled lets)": case(ca.SX, 1, chain, [0.5]),
        "chain (scan)": case(ca.SX, 1, chain, [0.5]),
        "rosenbrock x^2": case(ca.MX, ROSEN, rosen, np.full(ROSEN, 0.5)),
        "rosenbrock square()": case(ca.MX, ROSEN, rosen, np.full(ROSEN, 0.5)),
        "tanh MLP 500x500 (param weights)": case(ca.MX, MLP, mlp, np.full(MLP, 0.5)),
        "10-state recurrence, 1000 steps (unrolled)": case(ca.MX, REC_N, rec, np.full(REC_N, 0.1)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="10 repetitions instead of 50")
    ap.add_argument("--only", default="", help="only cases whose name contains this")
    ap.add_argument("--pin", type=int, default=None, metavar="CPU",
                    help="run everything on this one core (before the peers start their threads)")
    ap.add_argument("--grad-only", action="store_true",
                    help="time the peers' gradient alone (by default value and gradient, as eel's)")
    args = ap.parse_args()
    global GRAD_ONLY
    GRAD_ONLY = args.grad_only
    if args.pin is not None:
        os.sched_setaffinity(0, {args.pin})
    reps = 10 if args.quick else 50
    if not os.path.exists(EELC):
        sys.exit(f"{EELC} not found: run `cargo build --release --bin eelc` first")
    models = {k: v for k, v in eel_models().items() if args.only in k}
    peers = {"JAX": jax_cases(), "CasADi": casadi_cases()}
    for name, p in peers.items():
        if p is None:
            print(f"({name} is not installed: skipped)")
    load = os.getloadavg()[0]
    pinned = f"; pinned to core {args.pin}" if args.pin is not None else ""
    print(f"load average at start: {load:.2f} on {os.cpu_count()} cores{pinned}; times in ms (median of {reps})")
    head = ["benchmark", "eel f", "eel grad", "eel grad/f"]
    for name, p in peers.items():
        if p is not None:
            head += [f"{name} f", f"{name} grad"]
    head.append("eel grad / best peer grad")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    with tempfile.TemporaryDirectory() as d:
        for name, text in models.items():
            path = os.path.join(d, "case.eel")
            with open(path, "w") as fh:
                fh.write(text)
            ef, eg = time_eel(path, reps)
            row = [name, f"{ef:.3f}", f"{eg:.3f}", f"{eg / ef:.2f}"]
            best = None
            for pname, p in peers.items():
                if p is None:
                    continue
                f, g = p[name]
                pf, pg = median_ms(f, reps), median_ms(g, reps)
                row += [f"{pf:.3f}", f"{pg:.3f}"]
                best = pg if best is None else min(best, pg)
            row.append(f"{eg / best:.2f}" if best else "-")
            print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
