"""Ahead-of-time export (``jax.export``) against JAX's persistent compilation cache, for the
kernel that costs `jaxpose track` of a keypoint session the most to trace: the robust
triangulation's search over view sets (``triangulate_robust``, 6 cameras, 600 points).

Each case runs in a fresh process, timed from before ``import jaxpose`` to the first result:

- ``jit cold``: an empty cache folder (trace, lower, compile);
- ``jit warm``: the same folder again (trace and lower; the compiled code read back);
- ``aot cold`` / ``aot warm``: the kernel exported once (untimed, written to a file), then
  deserialized and called with an empty cache folder, and again with that folder warm
  (no trace of jaxpose's code: deserialize, a small wrapper lowered, compiled or read back).
  ``Exported.serialize`` needs the ``flatbuffers`` package; without it the same object is
  pickled instead (the same StableHLO read back, without flatbuffers' parse).

    python experiments/bench_aot_export.py [--repeat 3]

The last line prints the ratio jit warm / aot warm (the first call's seconds, min of repeats).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import dataclasses, pickle, sys, time
t0 = time.perf_counter()
mode, blob_file = sys.argv[1], sys.argv[2]
import numpy as np
from jaxpose import compile_cache
compile_cache.enable()
import jax
import jax.numpy as jnp
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.triangulate import triangulate_robust

N_CAMS, N_POINTS = 6, 600

def flat(rvec, tvec, focal, center, dist, uv, w):
    rig = Camera(rvec, tvec, focal, center, dist)
    return tuple(triangulate_robust(rig, uv, w, threshold_px=8.0))

rng = np.random.default_rng(0)
angles = np.linspace(0, 2 * np.pi, N_CAMS, endpoint=False)
rvec = np.stack([np.zeros(N_CAMS), angles, np.zeros(N_CAMS)], -1)
args = (
    rvec, np.tile([0.0, 0.0, 400.0], (N_CAMS, 1)), np.full((N_CAMS, 2), 900.0),
    np.tile([320.0, 240.0], (N_CAMS, 1)), np.zeros((N_CAMS, 5)),
    rng.uniform(200, 400, (N_CAMS, N_POINTS, 2)), np.ones((N_CAMS, N_POINTS)),
)
t1 = time.perf_counter()
if mode == "save":
    specs = [jax.ShapeDtypeStruct(np.shape(a), jnp.float64) for a in args]
    exported = jax.export.export(jax.jit(flat))(*specs)
    try:
        blob = exported.serialize()
    except ImportError:  # serialize() needs the flatbuffers package: pickle the same object
        # (less its derivative's closure, which the forward call does not need)
        blob = b"pickle" + pickle.dumps(dataclasses.replace(exported, _get_vjp=None))
    open(blob_file, "wb").write(blob)
    sys.exit(0)
if mode == "jit":
    out = jax.jit(flat)(*args)
else:
    blob = open(blob_file, "rb").read()
    if blob.startswith(b"pickle"):
        exported = pickle.loads(blob[len(b"pickle"):])
    else:
        exported = jax.export.deserialize(blob)
    out = exported.call(*args)
jax.block_until_ready(out)
t2 = time.perf_counter()
print(f"{t2 - t0:.3f} {t2 - t1:.3f}")
"""


def child(mode: str, blob: Path, cache: Path) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAXPOSE_CACHE_DIR": str(cache)}
    env.pop("JAXPOSE_NO_CACHE", None)
    done = subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(blob)],
        env=env,
        capture_output=True,
        text=True,
    )
    if done.returncode:
        raise SystemExit(f"{mode} failed:\n{done.stderr[-3000:]}")
    whole, call = (float(x) for x in done.stdout.split()[-2:]) if mode != "save" else (0, 0)
    return whole, call


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    best: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        blob = Path(tmp) / "triangulate_robust.jaxexport"
        child("save", blob, Path(tmp) / "unused")
        print(f"exported: {blob.stat().st_size} bytes")
        for r in range(args.repeat):
            for kind in ("jit", "aot"):
                cache = Path(tmp) / f"cache-{kind}-{r}"
                for phase in ("cold", "warm"):
                    whole, call = child(kind, blob, cache)
                    name = f"{kind} {phase}"
                    print(f"{name}: whole {whole:.2f} s, first call {call:.2f} s", flush=True)
                    if name not in best or call < best[name][1]:
                        best[name] = (whole, call)
    print("min over repeats (whole process / first call):")
    for name, (whole, call) in best.items():
        print(f"  {name}: {whole:.2f} s / {call:.2f} s")
    print(
        f"ratio jit warm / aot warm (first call): {best['jit warm'][1] / best['aot warm'][1]:.2f}"
    )


if __name__ == "__main__":
    main()
