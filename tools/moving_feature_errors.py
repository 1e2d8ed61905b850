"""Where a sweep taken while driving goes wrong: per-feature errors against the truth.

    python tools/moving_feature_errors.py [--seeds K] [--scenario NAME] [--speed M/S] [--sweep S]

For every feature of every sweep the error against the map feature the true middle pose
sees (nearest in the feature's own units; an error with NIS above 50 counts as an
outlier, a feature with no true counterpart), split by the steps on a straight leg, the
steps next to a waypoint turn, and the end stops (half a sweep standing). The sweeps are
drawn once per seed and processed five ways: at a stop (the stop-and-go run of the same
seed), raw (no correction), deskewed with the profile fitted as if the robot stood,
deskewed with the drift-aware fit (what ``[path] continuous`` does), and the same with the
*true* ping poses instead of the odometry's (what is left is the extraction's own error).
Then the class confusion (true corners extracted as walls) and the EKF's mean NIS over
its matches, stop-and-go against continuous.
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict

import numpy as np

import graphloc
from factors import wrap_angle
from factors.corners import predict_corners
from factors.lines import predict_lines
from graphloc.measurements import FeatureKind
from graphloc.runner import resolve_scenario
from graphloc.sensing import moving
from graphloc.sensing.features import extract_features
from graphloc.world.motion import plan_stops, simulate_odometry

OUTLIER_NIS = 50.0


def _error(f, pose, lines, corners) -> tuple[np.ndarray, float]:
    if f.kind == FeatureKind.WALL:
        z, _, _ = predict_lines(*pose, lines, line_jacobian=False)
        d = np.column_stack((wrap_angle(f.z[0] - z[:, 0]), f.z[1] - z[:, 1]))
    else:
        z, _, _ = predict_corners(*pose, corners)
        d = np.asarray(f.z) - z
    nis = np.einsum("ki,ij,kj->k", d, np.linalg.inv(f.covariance), d)
    k = int(np.argmin(nis))
    return d[k], float(nis[k])


def _drives(poses, odo, robot, i):
    m = len(poses)
    tb = moving.true_drive(poses, i - 1, robot) if i > 0 else None
    ta = moving.true_drive(poses, i, robot) if i + 1 < m else None
    ob = moving.odometry_drive(odo[i - 1], robot) if i > 0 else None
    oa = moving.odometry_drive(odo[i], robot) if i + 1 < m else None
    return (tb, ta), (ob, oa)


def _report(base, args, rows, confusion, nis, n_steps) -> None:
    print(
        f"{base.name}, seeds {base.seed}-{base.seed + args.seeds - 1}, {args.speed} m/s, "
        f"{args.sweep} s sweeps: feature error against the truth (outlier: NIS > 50)"
    )
    print(
        f"{'':24}{'steps':10}{'kind':8}{'n':>6}{'outl.':>7}{'mean e1':>9}{'mean e2':>9}"
        f"{'std e1':>8}{'std e2':>8}{'NIS':>6}"
    )
    for (name, where, kind), r in rows.items():
        a = np.asarray(r)
        good = a[a[:, 2] <= OUTLIER_NIS]
        print(
            f"{name:24}{where:10}{kind:8}{len(a):6d}{len(a) - len(good):7d}"
            f"{good[:, 0].mean():+9.4f}{good[:, 1].mean():+9.4f}"
            f"{good[:, 0].std():8.4f}{good[:, 1].std():8.4f}{good[:, 2].mean():6.2f}"
        )
    print("(e1, e2: wall φ rad and r m; corner x and y m, sensor frame of the middle)")
    print("\ntrue corners extracted as walls / all true corners:")
    for name, c in confusion.items():
        n = c[("corner", "corner")] + c[("corner", "wall")]
        print(f"  {name:24}{c[('corner', 'wall')]:5d} / {n:5d} ({c[('corner', 'wall')] / n:.1%})")
    for label in ("stop", "moving"):
        mean = sum(nis[label]) / max(sum(nis[label + " n"]), 1.0)
        per_step = sum(nis[label + " n"]) / (args.seeds * n_steps)
        print(
            f"EKF {label:7}: mean NIS {mean:.2f} over {per_step:.1f} matches per step "
            f"(2 dof: 2.00 expected)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--scenario", default="corridor")
    parser.add_argument("--speed", type=float, default=0.3)
    parser.add_argument("--sweep", type=float, default=2.0)
    args = parser.parse_args()
    base = resolve_scenario(args.scenario)
    cont = base.with_overrides(
        path={"continuous": True, "speed_mps": args.speed, "sweep_s": args.sweep}
    )
    wm = base.world_map
    lines, corners = np.asarray(wm.lines, float), np.asarray(wm.corner_points, float)
    rows: dict[tuple[str, str, str], list] = defaultdict(list)
    confusion: dict[str, Counter] = defaultdict(Counter)
    nis: dict[str, list[float]] = defaultdict(list)
    cfg = base.sonar
    for seed in range(base.seed, base.seed + args.seeds):
        odo_rng, sonar_rng, _ = np.random.default_rng(seed).spawn(3)
        poses = plan_stops(base.path.waypoints, base.path.step_m, base.path.laps)
        odo = simulate_odometry(poses, base.odometry, odo_rng)
        times = moving.ping_times(cfg.n_bearings, args.sweep)
        stop_run = graphloc.simulate(base, seed=seed)
        for label, run in (("stop", stop_run), ("moving", graphloc.simulate(cont, seed=seed))):
            loc = graphloc.localize(run, "ekf")
            ok = loc.n_accepted > 0
            nis[label].append(float(np.sum(loc.nis_mean[ok] * loc.n_accepted[ok])))
            nis[label + " n"].append(float(np.sum(loc.n_accepted)))
        for i in range(len(poses)):
            (tb, ta), (ob, oa) = _drives(poses, odo, base.odometry, i)
            heads = [poses[j, 2] for j in (i - 1, i, i + 1) if 0 <= j < len(poses)]
            turn = max(abs(wrap_angle(h - poses[i, 2])) for h in heads) > 1e-6
            where = "end" if tb is None or ta is None else ("turn" if turn else "straight")
            true_motion = moving.sweep_motion(tb, ta, times, args.speed)
            odo_motion = moving.sweep_motion(ob, oa, times, args.speed)
            pings = moving._compose(poses[i], true_motion)
            scan = moving.simulate_moving_scan(wm, pings, cfg.n_bearings // 2, cfg, sonar_rng)
            step = cfg.bearing_step_rad
            fixed = tuple(extract_features(scan, cfg).features)
            drift = tuple(extract_features(scan, cfg, ping_poses=odo_motion).features)
            drift_true = tuple(extract_features(scan, cfg, ping_poses=true_motion).features)
            variants = {
                "at a stop": stop_run.steps[i].features,
                "raw": fixed,
                "deskewed, standing fit": moving.deskew_features(fixed, odo_motion, step),
                "deskewed, drift fit": moving.deskew_features(drift, odo_motion, step),
                "true ping poses": moving.deskew_features(drift_true, true_motion, step),
            }
            for name, feats in variants.items():
                for f in feats:
                    d, q = _error(f, poses[i], lines, corners)
                    rows[(name, where, f.kind.value)].append((*d, q))
                    if f.true_kind is not None:
                        confusion[name][(f.true_kind.value, f.kind.value)] += 1
    _report(base, args, rows, confusion, nis, len(poses))


if __name__ == "__main__":
    main()
