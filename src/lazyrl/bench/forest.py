"""Benchmark of the compiled kd-tree forest (:class:`lazyrl.memory.forest.Forest`).

For n points (10k, 100k, 1M; quick: 10k, 100k) of four data sets — uniform in [0, 1]³ and
[0, 1]⁵, and clustered in 3 and 5 dimensions (90 % in a Gaussian blob of sd 0.05 at the
centre, 10 % uniform: a memory an agent filled is dense where it goes) — measured side by
side for the forest (which :class:`lazyrl.memory.index.NeighbourIndex` is), scipy's C++
``cKDTree`` over the same points (static: it cannot insert) and brute force in numpy (up to
100k):

* ``build_s``: one batched insert of all n points;
* ``knn_us``: one k-nearest query (k = 20, radius 0.3) from Python, queries drawn like the
  data; ``kernel_us`` (forest only): the same query from compiled code (:func:`knn_into` in
  a numba loop, no Python per query);
* ``b32_us``: one call with a batch of 32 queries;
* ``ins_us`` (forest only): one insert, amortised over enough inserts to include the trees'
  merges.

Compile time of the kernels is measured in fresh processes (a cold numba cache, then warm).
See docs/design.md §3.7 and §8.5: the index, and a benchmark beside every hot path.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from lazyrl.bench._common import format_table, timeit
from lazyrl.memory.distances import sq_distances
from lazyrl.memory.forest import Forest, knn_batch
from lazyrl.types import FloatArray

K, RADIUS, BATCH = 20, 0.3, 32
SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (10_000, 100_000)
BRUTE_MAX = 100_000
DATA = (("uniform", 3), ("uniform", 5), ("clustered", 3), ("clustered", 5))


def sample(kind: str, n: int, dim: int, rng: np.random.Generator) -> FloatArray:
    """``n`` points: uniform in the unit box, or 90 % in a blob (sd 0.05) and 10 % uniform."""
    if kind == "uniform":
        return rng.random((n, dim))
    pts = 0.5 + 0.05 * rng.standard_normal((n, dim))
    out = rng.random(n) < 0.1
    pts[out] = rng.random((int(out.sum()), dim))
    return pts


def _brute_knn(pts: FloatArray, q: FloatArray, k: int, r2: float) -> tuple[Any, Any]:
    """The fastest plain-numpy exact answer: all distances by the one formula,
    ``argpartition``, then the k sorted by (d2, id) and cut at the radius."""
    d2 = sq_distances(pts[None, :, :], np.atleast_2d(q)[:, None, :])
    part = np.argpartition(d2, k - 1, axis=1)[:, :k]
    pd2 = np.take_along_axis(d2, part, axis=1)
    order = np.lexsort((part, pd2), axis=-1)
    ids, out_d2 = np.take_along_axis(part, order, 1), np.take_along_axis(pd2, order, 1)
    return np.where(out_d2 <= r2, ids, -1), out_d2


def _per_query(fn: Callable[[FloatArray], Any], qs: FloatArray, repeat: int) -> float:
    """Microseconds per call of ``fn(q)`` over the rows of ``qs`` (best of ``repeat``)."""
    t = timeit(lambda: [fn(q) for q in qs], repeat=repeat)
    return round(t.best / len(qs) * 1e6, 2)


def _index_row(name: str, index: Any, knn: Callable[..., Any], qs: FloatArray,
               new: FloatArray, repeat: int) -> dict[str, Any]:
    b32 = qs[:BATCH]
    t_b = timeit(lambda: knn(b32, K, RADIUS), repeat=repeat).best
    t0 = time.perf_counter()
    for p in new:
        index.add(p)
    t_ins = (time.perf_counter() - t0) / len(new)
    return {"method": name, "knn_us": _per_query(lambda q: knn(q, K, RADIUS), qs, repeat),
            "b32_us": round(t_b * 1e6, 1), "ins_us": round(t_ins * 1e6, 2)}


def _forest_kernel_us(f: Forest, qs: FloatArray, repeat: int) -> float:
    out_ids = np.empty((len(qs), K), dtype=np.int64)
    out_d2 = np.empty((len(qs), K))
    fa = f.kernel_args()
    t = timeit(lambda: knn_batch(fa, qs, K, RADIUS * RADIUS, out_ids, out_d2), repeat=repeat)
    return round(t.best / len(qs) * 1e6, 2)


def _rows_for(kind: str, dim: int, n: int, quick: bool,
              rng: np.random.Generator) -> list[dict[str, Any]]:
    pts, qs = sample(kind, n, dim, rng), sample(kind, 200, dim, rng)
    # enough inserts to pass several buffer flushes (threshold 2√n) and their merges
    new = sample(kind, max(2000, int(8 * np.sqrt(n))), dim, rng)
    repeat = 3 if quick else 5
    head = {"data": f"{kind}-{dim}d", "n": n}
    t0 = time.perf_counter()
    f = Forest(dim, capacity=n + len(new))
    f.add_batch(pts)
    t_f = time.perf_counter() - t0
    t0 = time.perf_counter()
    tree = cKDTree(pts, leafsize=16)
    t_ix = time.perf_counter() - t0

    def scipy_knn(q: FloatArray, k: int, r: float) -> Any:
        return tree.query(q, k, distance_upper_bound=r * (1 + 1e-9))

    a, b = f.knn(qs, K, RADIUS), scipy_knn(qs, K, RADIUS)
    if not np.allclose(np.sqrt(a[1]), b[0], rtol=1e-12, atol=0):
        raise AssertionError(f"forest and cKDTree disagree on {head}")
    kern = _forest_kernel_us(f, qs, repeat)
    b32 = qs[:BATCH]
    rows = [{**head, "build_s": round(t_f, 3),
             **_index_row("forest", f, f.knn, qs, new, repeat), "kernel_us": kern},
            {**head, "build_s": round(t_ix, 3), "method": "scipy-cKDTree",
             "knn_us": _per_query(lambda q: scipy_knn(q, K, RADIUS), qs, repeat),
             "b32_us": round(timeit(lambda: scipy_knn(b32, K, RADIUS), repeat=repeat).best
                             * 1e6, 1)}]
    if n <= BRUTE_MAX:
        r2 = RADIUS * RADIUS
        t_b = timeit(lambda: _brute_knn(pts, qs[:BATCH], K, r2), repeat=repeat).best
        rows.append({**head, "method": "brute-numpy",
                     "knn_us": _per_query(lambda q: _brute_knn(pts, q, K, r2), qs[:50], repeat),
                     "b32_us": round(t_b * 1e6, 1)})
    return rows


_COMPILE_SCRIPT = """
import json, time
t0 = time.perf_counter()
import numpy as np
from lazyrl.memory.forest import Forest
t1 = time.perf_counter()
f = Forest(3, min_buffer=4)
f.add_batch(np.random.default_rng(0).random((100, 3)))
f.add([0.5, 0.5, 0.5])
f.replace(0, [0.1, 0.2, 0.3])
f.remove(1)
f.knn(np.full((2, 3), 0.5), 5, 0.3)
f.ball([0.5, 0.5, 0.5], 0.2)
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_calls_s": t2 - t1}))
"""


def compile_times() -> dict[str, float]:
    """Seconds to import the forest and make its first calls, in a fresh process with an
    empty numba cache (compiling every kernel) and again with the cache warm."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold", "warm"):
            res = subprocess.run([sys.executable, "-c", _COMPILE_SCRIPT], env=env,
                                 capture_output=True, text=True, check=True)
            got = json.loads(res.stdout.strip().splitlines()[-1])
            out[f"{label}_import_s"] = round(got["import_s"], 3)
            out[f"{label}_first_calls_s"] = round(got["first_calls_s"], 3)
    return out


def run(quick: bool = False, echo: bool = False) -> dict[str, Any]:
    """Run the forest benchmark; ``quick`` stops at 100k points and repeats less.

    Returns ``{"name", "rows", "compile", "notes"}``; ``echo`` prints the tables.
    """
    rng = np.random.default_rng(0)
    warm = Forest(3)  # load (or compile) the kernels before anything is timed
    warm.add_batch(rng.random((200, 3)))
    warm.knn(rng.random(3), K, RADIUS)
    rows = []
    for n in QUICK_SIZES if quick else SIZES:
        for kind, dim in DATA:
            rows.extend(_rows_for(kind, dim, n, quick, rng))
            if echo:
                print(format_table(rows[-3:] if n <= BRUTE_MAX else rows[-2:]), flush=True)
    comp = compile_times()
    notes = [
        f"k={K}, radius={RADIUS}; times are microseconds per query (batch: per call of "
        f"{BATCH}) and per insert, best of several repeats, wall clock on a shared machine",
        "the forest's distances equal cKDTree's on every data set (checked here) and its "
        "answers equal brute force (tests/memory/test_forest.py)",
        "compile: fresh processes with an empty numba cache, then with it warm: "
        + ", ".join(f"{k}={v}" for k, v in comp.items()),
    ]
    if echo:
        print(format_table(rows))
        print(format_table([comp]))
    return {"name": "forest", "rows": rows, "compile": comp, "notes": notes}
