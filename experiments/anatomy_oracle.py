"""What limits the ``sequence`` method: a finished sequence run tracked again with the true
anatomy in part or whole (synthetic sessions: the truth is read here, never by the run).

The run's second pass (:mod:`jaxpose.track.sequence`: every frame tracked with the estimated
anatomy) is repeated with

- ``solve``: the sequence solve's anatomy, as the run (its row reproduces the run's);
- ``true_lengths``: the true link lengths, the solve's roots;
- ``true_roots``: the solve's lengths, the true roots (each root's offset in the body frame);
- ``true_anatomy``: both true,

each in a run folder of its own beside the original (``RUN_oracle_<what>``), which reuses the
original's per-frame chunks: only the second pass is computed. Prints, per row, the joint
error's mean / p95 / max and the mean error per joint index (joint 0: the roots); then, from
the solve, the frames' share of what is known of each root's horizontal place and height
(:func:`jaxpose.fit.sequence.frames_share`). The gap between ``solve`` and ``true_roots`` is
the part of the error that only the roots' place explains; a height share near 0 says that
the frames cannot reduce it.

    jaxpose run configs/sequence.toml          # the run (once)
    python experiments/anatomy_oracle.py configs/sequence.toml
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

ROWS = ("solve", "true_lengths", "true_roots", "true_anatomy")


def _copy_first_pass(src: Path, dst: Path) -> None:
    """The run folder without its second pass and outputs (its per-frame chunks kept)."""
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.is_file() and f.suffix in (".toml", ".json") and f.name != "report.json":
            shutil.copy2(f, dst / f.name)
    (dst / "chunks").mkdir()
    for f in (src / "chunks").iterdir():
        if f.is_file():
            shutil.copy2(f, dst / "chunks" / f.name)


def true_anatomy(session, rig, model, clicks):
    """The true link lengths and root offsets in the run's frame (the true rig mapped onto
    the calibrated one by the similarity of the camera centres)."""
    from jaxpose.experiment.evaluate import alignment_to_truth
    from jaxpose.io.rigfile import read_rig

    sim = alignment_to_truth(rig, read_rig(session.truth_dir / "calibration.toml")[0])
    sim = sim["similarity"]
    with np.load(session.truth_dir / "joints.npz") as z:
        truth = np.asarray(z["joints"], float)
    back = ((truth - sim.translation) @ sim.rotation) / sim.scale  # true rig -> run's frame
    lengths = np.linalg.norm(np.diff(back, axis=2), axis=-1).mean(0)
    offsets = back[clicks.frame, :, 0] - np.asarray(model.rest_joints)[:, 0]
    return lengths, offsets


def evaluate(session_dir, run: str) -> dict:
    from jaxpose.experiment.evaluate import evaluate_run

    ev = evaluate_run(session_dir, run, quiet=True)
    return ev["methods"]["sequence"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="an experiment config listing `sequence`")
    args = parser.parse_args()

    from jaxpose.experiment.config import load_experiment
    from jaxpose.io.atomic import save_npz
    from jaxpose.io.session import load_session
    from jaxpose.track import adapters
    from jaxpose.track.pipeline import load_rig_for, track_session
    from jaxpose.track.sequence import anatomy_path

    experiment = load_experiment(args.config)
    session = load_session(experiment.experiment.session)
    run0 = experiment.experiment.run
    src = session.run_dir(run0)
    if not anatomy_path(src).is_file() or not (src / "poses.npz").is_file():
        raise SystemExit(f"{src}: no finished sequence run; run `jaxpose run {args.config}`")
    with np.load(anatomy_path(src)) as z:
        solved = {k: z[k] for k in z.files}
    rig, _ = load_rig_for(session)
    model, clicks, _ = adapters.load_model(session, rig, None, experiment.fit)
    lengths, offsets = true_anatomy(session, rig, model, clicks)
    choice = {
        "solve": (solved["lengths"], solved["root_offsets"]),
        "true_lengths": (lengths, solved["root_offsets"]),
        "true_roots": (solved["lengths"], offsets),
        "true_anatomy": (lengths, offsets),
    }
    print(
        f"session {session.root.name}, run {run0}: link lengths' error (solve − truth) "
        f"mean |.| per link {np.abs(solved['lengths'] - lengths).mean(0).round(3).tolist()} mm;"
        f" roots' offset error |.| mean "
        f"{np.linalg.norm(solved['root_offsets'] - offsets, axis=-1).mean():.3f} mm"
    )
    results = {}
    for name in ROWS:
        run = f"{run0}_oracle_{name}"
        dst = session.run_dir(run)
        _copy_first_pass(src, dst)
        L, off = choice[name]
        save_npz(anatomy_path(dst), **{**solved, "lengths": L, "root_offsets": off})
        track_session(session.root, experiment, run_name=run, progress=False)
        results[name] = evaluate(session.root, run)
    print()
    n_joints = len(next(iter(results.values()))["per_joint"])
    print(
        "| anatomy | mean | p95 | max | " + " | ".join(f"joint {j}" for j in range(n_joints)) + " |"
    )
    print("|---|---|---|---|" + "---|" * n_joints)
    for name, e in results.items():
        pj = e["per_joint"]
        print(
            f"| {name} | {e['mean']:.3f} | {e['p95']:.3f} | {e['max']:.3f} | "
            + " | ".join(f"{pj[j]['mean']:.3f}" for j in pj)
            + " |"
        )
    if "prior_cov" in solved:
        from jaxpose.fit.sequence import frames_share

        share = np.asarray(
            frames_share(solved["prior_cov"], solved["anatomy_cov"], solved["body_axes"])
        )
        print()
        print(
            "frames' share of what is known of each root (the rest is the clicks'): "
            f"horizontal {share[:, :2].mean():.0%} (per leg and axis {share[:, :2].min():.0%}"
            f"-{share[:, :2].max():.0%}), height {share[:, 2].mean():.1%} "
            f"({share[:, 2].min():.1%}-{share[:, 2].max():.1%}); coxa length "
            f"{share[:, 3].mean():.0%}"
        )
    out = session.run_dir(run0) / "anatomy_oracle.json"
    rows = {k: {m: v[m] for m in ("mean", "p95", "max")} for k, v in results.items()}
    out.write_text(json.dumps(rows, indent=1))
    print(f"\nwritten: {out}")


if __name__ == "__main__":
    main()
