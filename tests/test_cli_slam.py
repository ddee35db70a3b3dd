"""``quadnav slam`` on a tiny synthetic CARMEN log: whole outputs, accuracy, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from nav.slam.carmen import CarmenLog
from nav.slam.matcher import raycast_occupied, synthetic_room
from sim.cli import main


def _synthetic_log(path: Path, n: int = 60, kind: str = "FLASER") -> np.ndarray:
    """Drive 3/4 of an ellipse in the room's left part (about 0.2 m steps), write FLASER lines
    (181 beams over 180 deg) or ROBOTLASER1 lines (a 240-deg scanner of 8 m, 241 beams) with
    the true poses as the reference; returns the (n, 3) true poses."""
    res = 0.05
    occ, org = synthetic_room(res)
    rng = np.random.default_rng(7)
    wide = np.radians(240.0)
    angles = (
        CarmenLog.beam_angles(181) if kind == "FLASER" else np.linspace(-wide / 2, wide / 2, 241)
    )
    t = np.linspace(0.0, 1.5 * np.pi, n)
    xs = 2.0 + 1.0 * np.cos(t)
    ys = 4.0 + 2.5 * np.sin(t)
    yaw = np.arctan2(np.gradient(ys), np.gradient(xs))
    poses = np.stack([xs, ys, yaw], axis=1)
    lines = ["# synthetic", "PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for k, p in enumerate(poses):
        r = raycast_occupied(occ, res, org, p, angles, 8.0)
        r = np.where(np.isfinite(r), r + rng.normal(0, 0.005, r.shape), 81.91)
        pose = f"{p[0]:.4f} {p[1]:.4f} {p[2]:.5f}"
        stamp = f"{0.1 * k + 0.05:.3f}"
        lines.append(f"ODOM 0 0 0 0 0 0 {0.1 * k:.3f} host {0.1 * k:.3f}")
        if kind == "FLASER":
            vals = " ".join(f"{v:.3f}" for v in r)
            lines.append(f"FLASER 181 {vals} {pose} {pose} {stamp} host 0")
        else:
            vals = " ".join(f"{v:.3f}" for v in np.minimum(r, 8.0))
            head = f"ROBOTLASER1 1 {-wide / 2:.6f} {wide:.6f} {wide / 240:.8f} 8.0 0.01 0"
            lines.append(f"{head} 241 {vals} 0 {pose} {pose} 0 0 0 0 0 {stamp} host 0")
    path.write_text("\n".join(lines) + "\n")
    return poses


def test_slam_writes_whole_outputs(tmp_path: Path) -> None:
    log = tmp_path / "room.log"
    truth = _synthetic_log(log)
    out = tmp_path / "out"
    assert main(["slam", str(log), "--out", str(out), "--no-progress"]) == 0
    names = {"estimate.tum", "map.yaml", "map.pgm", "report.png", "metrics.json"}
    assert names <= {p.name for p in out.iterdir()}
    m = json.loads((out / "metrics.json").read_text())
    assert m["scans"] == len(truth)
    assert m["ate_rmse_m"] < 0.03
    assert m["stamps_back"] == 0
    assert 0.0 < m["rpe_trans_mean_m"] < 0.02 and 0.0 < m["rpe_rot_mean_deg"] < 1.0
    tum = np.loadtxt(out / "estimate.tum")
    assert tum.shape == (len(truth), 8)
    assert np.allclose(np.linalg.norm(tum[:, 4:], axis=1), 1.0)
    img = cv2.imread(str(out / "map.pgm"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(img)) <= {0, 205, 254}
    assert (img == 0).sum() > 100 and (img == 254).sum() > 1000
    assert "trinary" in (out / "map.yaml").read_text()


def test_slam_on_robotlaser1_uses_the_scans_geometry(tmp_path: Path) -> None:
    log = tmp_path / "wide.log"
    truth = _synthetic_log(log, kind="ROBOTLASER1")
    out = tmp_path / "out"
    assert main(["slam", str(log), "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scans"] == len(truth) and m["ate_rmse_m"] < 0.03


def test_stamps_going_back_are_counted_and_warned(capsys: pytest.CaptureFixture[str]) -> None:
    from sim.commands.slam import _stamps_back

    assert _stamps_back(np.array([0.0, 1.0, 0.5, 2.0, 1.9, 3.0]), "x.log") == 2
    err = capsys.readouterr().err
    assert "x.log: 2 scans' time stamps go back (the first, scan 3 of 6, by 0.500 s)" in err
    assert _stamps_back(np.array([0.0, 1.0, 1.0, 2.0]), "y.log") == 0  # ties are in order
    assert capsys.readouterr().err == ""


def test_bad_inputs_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["slam", str(tmp_path / "missing.log"), "--out", str(out)]) == 2
    bad = tmp_path / "bad.log"
    bad.write_text("FLASER 3 1.0 2.0\n")
    assert main(["slam", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "line 1" in err and "Traceback" not in err
    assert not out.exists()
    log = tmp_path / "room.log"
    _synthetic_log(log, n=5)
    assert main(["slam", str(log), "--out", str(out), "--resolution", "0"]) == 2
    assert main(["slam", str(log), "--out", str(out), "--odometry"]) == 2  # all-zero ODOM
