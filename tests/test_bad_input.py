"""Malformed input across the CLI: exit code 2, one line naming the problem, no traceback, and
no output directory that looks complete.

Cases run in-process through :func:`sim.cli.main` (argparse usage errors raise SystemExit(2)),
plus a few through a real subprocess to show that nothing reaches the terminal but one line.
"""

from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from floorplan_helpers import write_walled_map

from sim.cli import main

GOOD_START = ["--start", "1.0,7.5,0"]
GOOD_WP = ["--waypoints", "3.5,7.5,1.0"]
COMPLETE_MARKERS = ("metrics.json", "summary.json", "truth.tum", "map.yaml")


def _write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def _good_map(d: Path) -> Path:
    return write_walled_map(d / "good.yaml", np.zeros((40, 40)), wall_cells=3)


def _map_yaml(d: Path, body: str, image: bytes | None = b"P5\n4 4\n255\n" + bytes(16)) -> Path:
    if image is not None:
        _write(d / "img.pgm", image)
    return _write(d / "m.yaml", body)


MAP_KEYS = (
    "image: img.pgm\nresolution: 0.5\norigin: [0, 0, 0]\noccupied_thresh: 0.65\n"
    "free_thresh: 0.2\nnegate: 0\n"
)


def _corrupt_gzip() -> bytes:
    """A gzip stream with a byte in its deflate data flipped (zlib.error, not EOFError)."""
    raw = bytearray(gzip.compress(b"FLASER 3 1 2 3 0 0 0 0 0 0 1 host 1\n" * 200))
    raw[20] ^= 0xFF
    return bytes(raw)


def _folder(path: Path) -> Path:
    path.mkdir(parents=True)
    return path


def _office_with(d: Path, flag: str, text: str | bytes) -> list[str]:
    """A good office flight with ``flag`` (``--config`` or ``--vehicle``) naming a file of
    ``text``."""
    return [*_fly("office"), flag, str(_write(d / f"{flag[2:]}.yaml", text))]


# Each case: (id, builder(tmp) -> argv (the output dir is tmp/out), text the line must contain)
def _fly(m: str, *extra: str) -> list[str]:
    return ["fly", m, *GOOD_START, *GOOD_WP, *extra]


CASES = [
    # ---- map YAML and images
    ("map-missing", lambda d: _fly(str(d / "nope.yaml")), "nope.yaml"),
    ("map-yaml-syntax", lambda d: _fly(str(_map_yaml(d, "image: [img.pgm\n"))), "m.yaml"),
    ("map-yaml-list", lambda d: _fly(str(_map_yaml(d, "- 1\n- 2\n"))), "m.yaml"),
    (
        "map-no-image-key",
        lambda d: _fly(
            str(
                _map_yaml(
                    d,
                    "resolution: 0.05\norigin: [0, 0, 0]\n"
                    "occupied_thresh: 0.65\n"
                    "free_thresh: 0.196\nnegate: 0\n",
                )
            )
        ),
        "image",
    ),  # fmt: skip
    (
        "map-negative-resolution",
        lambda d: _fly(
            str(
                _map_yaml(
                    d,
                    "image: img.pgm\nresolution: -0.05\norigin: [0, 0, 0]\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n",
                )
            )
        ),
        "resolution",
    ),  # fmt: skip
    (
        "map-image-missing",
        lambda d: _fly(
            str(
                _map_yaml(
                    d,
                    "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n",
                )
            )
        ),
        "gone.pgm",
    ),  # fmt: skip
    (
        "map-image-garbage",
        lambda d: _fly(
            str(
                _map_yaml(
                    d,
                    "image: img.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n",
                    image=b"this is not an image at all",
                )
            )
        ),
        "img.pgm",
    ),  # fmt: skip
    (
        "map-check-garbage",
        lambda d: ["map", "check", str(_write(d / "x.yaml", b"\xff\xfe\x00"))],
        "x.yaml",
    ),  # fmt: skip
    # ---- configs
    (
        "config-unknown-key",
        lambda d: _fly("office", "--config", str(_write(d / "c.yaml", "speed: 3\n"))),
        "unknown key",
    ),  # fmt: skip
    (
        "config-wrong-type",
        lambda d: _fly("office", "--config", str(_write(d / "c.yaml", "max_time_s: soon\n"))),
        "max_time_s",
    ),  # fmt: skip
    (
        "config-nested-unknown",
        lambda d: _fly("office", "--config", str(_write(d / "c.yaml", "imu:\n  foo: 1\n"))),
        "imu.foo",
    ),  # fmt: skip
    ("config-missing", lambda d: _fly("office", "--config", str(d / "none.yaml")), "none.yaml"),
    # ---- waypoint and start strings
    (
        "waypoints-two-numbers",
        lambda d: ["fly", "office", *GOOD_START, "--waypoints", "3,7.5"],
        "--waypoints",
    ),  # fmt: skip
    (
        "waypoints-letters",
        lambda d: ["fly", "office", *GOOD_START, "--waypoints", "a,b,c"],
        "--waypoints",
    ),  # fmt: skip
    (
        "waypoints-empty",
        lambda d: ["fly", "office", *GOOD_START, "--waypoints", "  "],
        "no waypoints",
    ),  # fmt: skip
    (
        "waypoints-nan",
        lambda d: ["fly", "office", *GOOD_START, "--waypoints", "nan,7.5,1"],
        "non-finite",
    ),  # fmt: skip
    ("start-semicolon", lambda d: ["fly", "office", "--start", "1;7.5", *GOOD_WP], "--start"),
    # ---- CARMEN logs
    ("carmen-missing", lambda d: ["slam", str(d / "none.log")], "none.log"),
    (
        "carmen-malformed-flaser",
        lambda d: ["slam", str(_write(d / "bad.log", "FLASER 3 1.0 2.0\n"))],
        "line 1",
    ),
    (
        "carmen-binary",
        lambda d: ["slam", str(_write(d / "bin.log", bytes(range(256)) * 4))],
        "bin.log",
    ),  # fmt: skip
    (
        "carmen-bad-gzip",
        lambda d: ["slam", str(_write(d / "bad.gz", b"not gzip data"))],
        "bad.gz",
    ),  # fmt: skip
    (
        "carmen-gzip-of-nothing",
        lambda d: ["slam", str(_write(d / "empty.gz", gzip.compress(b"")))],
        "no laser scan",
    ),  # fmt: skip
    # ---- flags
    ("fault-unknown", lambda d: _fly("office", "--fault", "gps-loss@1-2"), "known:"),
    ("fault-reversed", lambda d: _fly("office", "--fault", "lidar-dropout@5-3"), "T1 must"),
    ("fault-negative", lambda d: _fly("office", "--fault", "lidar-dropout@-1-3"), "negative"),
    ("lidar-unknown", lambda d: _fly("office", "--lidar", "sick-lms"), "--lidar"),
    ("seed-not-int", lambda d: _fly("office", "--seed", "x"), "--seed"),
    ("eval-seeds-zero", lambda d: ["eval", "--maps", "office", "--seeds", "0"], "--seeds"),
    (
        "eval-unknown-mission",
        lambda d: ["eval", "--maps", "office", "--seeds", "1", "--mission", "teleport"],
        "--mission",
    ),  # fmt: skip
    (
        "eval-missing-map",
        lambda d: ["eval", "--maps", str(d / "m.yaml"), "--seeds", "1"],
        "m.yaml",
    ),  # fmt: skip
    (
        "eval-bad-fault",
        lambda d: ["eval", "--maps", "office", "--seeds", "1", "--fault", "x@1"],
        "--fault",
    ),  # fmt: skip
    (
        "eval-workers-zero",
        lambda d: ["eval", "--maps", "office", "--seeds", "1", "--workers", "0"],
        "--workers",
    ),  # fmt: skip
    # ---- numbers out of their physical range (session 28's sweep: each flew or crashed)
    *(
        (
            f"config-{name}",
            lambda d, body=body: _fly("office", "--config", str(_write(d / "c.yaml", body))),
            needle,
        )
        for name, body, needle in [
            ("negative-radius", "body: {radius_m: -1}\n", "body.radius_m: must be > 0"),
            ("zero-time", "max_time_s: 0\n", "max_time_s: must be > 0"),
            ("negative-noise", "imu: {gyro_noise_density: -1}\n", "imu.gyro_noise_density"),
            ("negative-latency", "match_latency_s: -1\n", "match_latency_s"),
            ("zero-physics-rate", "rates: {physics_hz: 0}\n", "rates.physics_hz"),
            ("rate-not-a-divisor", "rates: {physics_hz: 1200}\n", "attitude rate 500 Hz"),
            ("cruise-above-ceiling", "mission: {cruise_z_m: 10}\n", "mission.cruise_z_m"),
            (
                "negative-clearance",
                "mission: {waypoint_clear_m: -0.1}\n",
                "mission.waypoint_clear_m: must be >= 0",
            ),  # fmt: skip
        ]
    ),
    ("seed-negative", lambda d: _fly("office", "--seed", "-1"), "--seed: must be >= 0"),
    (
        "speed-without-viewer",
        lambda d: _fly("office", "--speed", "5"),
        "--speed: sets up the live viewer; give --viewer too",
    ),  # fmt: skip
    ("port-without-viewer", lambda d: _fly("office", "--port", "9000"), "--port: sets up"),
    ("speed-zero", lambda d: _fly("office", "--viewer", "--speed", "0"), "--speed: must be > 0"),
    (
        "map-yaml-duplicate-key",
        lambda d: _fly(
            str(
                _map_yaml(
                    d, "image: img.pgm\nimage: other.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                )
            )
        ),
        "line 2: YAML syntax error: duplicate key 'image'",
    ),  # fmt: skip
    (
        "config-duplicate-key",
        lambda d: _fly("office", "--config", str(_write(d / "c.yaml", "seed: 1\nseed: 2\n"))),
        "duplicate key 'seed'",
    ),  # fmt: skip
    (
        "config-odd-scalar",
        lambda d: _fly("office", "--config", str(_write(d / "c.yaml", "seed: 2001-02-30\n"))),
        "c.yaml: YAML value error: day is out of range",
    ),  # fmt: skip
    (
        "profile-odd-scalar",
        lambda d: _fly("office", "--vehicle", str(_write(d / "v.yaml", "mass_kg: 2001-02-30\n"))),
        "v.yaml: YAML value error: day is out of range",
    ),  # fmt: skip
    ("scan-off-map", lambda d: ["scan", "office", "--pose", "50", "50", "0"], "off the map"),
    (
        "map-show-not-an-image-name",
        lambda d: ["map", "show", "office", "--out", str(d / "x.txt")],
        "--out",
    ),  # fmt: skip
    (
        "map-show-dpi-zero",
        lambda d: ["map", "show", "office", "--out", str(d / "x.png"), "--dpi", "0"],
        "--dpi",
    ),  # fmt: skip
    (
        "slam-zero-beams",
        lambda d: ["slam", str(_write(d / "z.log", "FLASER 0 1 2 3 4 5 6 7 host 8\n"))],
        "beam count must be at least 1",
    ),  # fmt: skip
    (
        "slam-nothing-to-match",
        lambda d: [
            "slam",
            str(
                _write(
                    d / "zero.log",
                    "".join(
                        f"FLASER 20 {' '.join(['0.0'] * 20)} {k} 0 0 {k} 0 0 {k} host {k}\n"
                        for k in range(5)
                    ),
                )
            ),
        ],
        "nothing to match",
    ),  # fmt: skip
    (
        "slam-odometry-unstamped",
        lambda d: [
            "slam",
            "--odometry",
            str(
                _write(
                    d / "u.log",
                    "ODOM 3 5 0 0.1 0 0 0 host 0\n"
                    + "".join(f"FLASER 3 1 2 3 0 0 0 0 0 0 {t} host {t}\n" for t in (1, 2)),
                )
            ),
        ],
        "no time stamps",
    ),  # fmt: skip
    ("out-empty", lambda d: [*_fly("office"), "--out", ""], "--out: is empty"),
    # ---- found by the session-33 audit (each had exited 0 with a wrong run, or 1)
    (
        "start-space-inside-a-number",
        lambda d: ["fly", "office", "--start", "1 2,7.5", *GOOD_WP],
        "--start",
    ),  # fmt: skip
    (
        "map-image-not-a-regular-file",
        lambda d: _fly(str(_map_yaml(d, MAP_KEYS.replace("img.pgm", "/dev/zero"), image=None))),
        "not a regular file",
    ),  # fmt: skip
    (
        "map-resolution-absurd",
        lambda d: _fly(str(_map_yaml(d, MAP_KEYS.replace("0.5", "1e-300")))),
        "resolution: must lie in",
    ),  # fmt: skip
    (
        "map-origin-absurd",
        lambda d: _fly(str(_map_yaml(d, MAP_KEYS.replace("[0, 0, 0]", "[1.0e308, 0, 0]")))),
        "origin: x and y must lie within",
    ),  # fmt: skip
    (
        "cruise-above-the-altimeter",
        lambda d: _office_with(d, "--config", "mission: {cruise_z_m: 1.5}\n"),
        "0.2 m inside the altimeter",
    ),  # fmt: skip
    (
        "eval-cruise-above-the-ceiling",
        lambda d: [
            "eval",
            "--maps",
            "office",
            "--seeds",
            "1",
            "--config",
            str(_write(d / "c.yaml", "mission: {cruise_z_m: 10}\n")),
        ],
        "c.yaml: mission.cruise_z_m",
    ),  # fmt: skip
    (
        "config-key-named-as-the-file-not-a-flag",
        lambda d: _office_with(d, "--config", "lidar: foo\n"),
        "config.yaml: lidar: unknown scanner",
    ),  # fmt: skip
    (
        "config-low-battery-above-one",
        lambda d: _office_with(d, "--config", "mission: {low_battery_fraction: 5}\n"),
        "mission.low_battery_fraction: must lie in [0, 1]",
    ),  # fmt: skip
    (
        "config-one-bit-imu",
        lambda d: _office_with(d, "--config", "imu: {adc_bits: 1}\n"),
        "imu.adc_bits",
    ),  # fmt: skip
    (
        "vehicle-not-utf8",
        lambda d: _office_with(d, "--vehicle", b"\xff\xfe\x00"),
        "not UTF-8",
    ),  # fmt: skip
    (
        "vehicle-cutoff-above-full",
        lambda d: _office_with(d, "--vehicle", "battery: {cutoff_cell_v: 5.0}\n"),
        "battery.cutoff_cell_v",
    ),  # fmt: skip
    (
        "vehicle-one-motor-level",
        lambda d: _office_with(d, "--vehicle", "motor: {quantization_levels: 1}\n"),
        "motor.quantization_levels",
    ),  # fmt: skip
    (
        "scan-negative-seed",
        lambda d: [
            "scan",
            "office",
            "--pose",
            "1",
            "7.5",
            "0",
            "--seed",
            "-1",
            "--out",
            str(d / "s.json"),
        ],
        "--seed: must be an integer >= 0",
    ),  # fmt: skip
    (
        "slam-corrupt-gzip",
        lambda d: ["slam", str(_write(d / "c.log.gz", _corrupt_gzip()))],
        "cannot read the log",
    ),  # fmt: skip
    (
        "slam-a-folder-that-is-no-bag",
        lambda d: ["slam", str(_folder(d / "logs"))],
        "a folder, but no ROS bag",
    ),  # fmt: skip
    (
        "explore-duration-inf",
        lambda d: ["explore", "office", *GOOD_START, "--duration", "inf"],
        "--duration",
    ),  # fmt: skip
    (
        "eval-corrupt-results",
        lambda d: [
            "eval",
            "--maps",
            str(_good_map(d)),
            "--seeds",
            "1",
            "--out",
            str(_write(d / "res" / "results.csv", "a,b\n1,2\n").parent),
        ],
        "results.csv",
    ),  # fmt: skip
]


def _run(argv: list[str], capsys) -> tuple[int, str, str]:  # noqa: ANN001
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize(("builder", "needle"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_malformed_input_exits_2_with_one_line(tmp_path, capsys, builder, needle):
    out = tmp_path / "out"
    argv = builder(tmp_path)
    if "--out" not in argv and argv[0] != "map":  # map check takes no --out
        argv = [*argv, "--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0]
    assert "Traceback" not in err
    for marker in COMPLETE_MARKERS:
        assert not (out / marker).exists()


def test_there_are_at_least_twenty_cases():
    assert len(CASES) >= 20


@pytest.mark.parametrize("command", ["fly", "eval"])
def test_an_output_path_that_is_a_file(tmp_path, capsys, command):
    target = _write(tmp_path / "taken", "a file\n")
    argv = _fly("office") if command == "fly" else ["eval", "--maps", "office", "--seeds", "1"]
    code, _, err = _run([*argv, "--out", str(target)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "is a file" in err and target.read_text() == "a file\n"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (
            ["fly", "office", "--start", "1,7.5", "--waypoints", "1,2", "--out", "{tmp}/o"],
            "--waypoints",
        ),  # fmt: skip
        (
            [
                "fly",
                "office",
                "--start",
                "1,7.5",
                "--waypoints",
                "3,7.5,1",
                "--fault",
                "bad@1-2",
                "--out",
                "{tmp}/o",
            ],
            "--fault",
        ),  # fmt: skip
        (["slam", "{tmp}/none.log", "--out", "{tmp}/o"], "none.log"),
    ],
)
def test_no_traceback_reaches_the_terminal(tmp_path, argv, needle):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "sim.cli", *argv], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_a_truncated_image_gives_one_line_and_no_decoder_log(tmp_path):
    """A PGM whose pixels stop short: OpenCV's decoder logs its own error line to stderr
    unless silenced; the user sees quadnav's line only."""
    m = _map_yaml(
        tmp_path,
        "image: img.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n",
        image=b"P5\n10 10\n255\nabc",
    )
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "map", "check", str(m)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "img.pgm" in lines[0], proc.stderr


def test_a_value_beginning_with_a_minus_sign_is_a_value_not_an_option():
    from sim.cli import attach_negative_values, build_parser

    argv = ["goto", "m.yaml", "--start", "-0.5,1", "--goal", "-.5,-2,1", "--out", "o"]
    assert attach_negative_values(argv) == [
        "goto", "m.yaml", "--start=-0.5,1", "--goal=-.5,-2,1", "--out", "o"
    ]  # fmt: skip
    args = build_parser().parse_args(attach_negative_values(argv))
    assert (args.start, args.goal) == ("-0.5,1", "-.5,-2,1")
    # plain negative numbers are argparse's own, also as one of several values
    pose = ["scan", "m.yaml", "--pose", "-1", "2", "-0.5", "--out", "s.json"]
    assert attach_negative_values(pose) == pose
    assert build_parser().parse_args(pose).pose == [-1.0, 2.0, -0.5]


def test_ctrl_c_inside_a_compiled_kernel_is_an_interrupt_not_an_internal_error(capsys, monkeypatch):
    # numba's dispatcher reports a KeyboardInterrupt raised inside it as a SystemError
    import sim.commands.scan as scan

    def interrupted(args):  # noqa: ANN001, ANN202, ARG001
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as k:
            raise SystemError("CPUDispatcher returned a result with an exception set") from k

    monkeypatch.setattr(scan, "run", interrupted)
    code, _, err = _run(["scan", "office", "--pose", "1", "7.5", "0", "--out", "x.json"], capsys)
    assert code == 130
    assert err.strip() == "quadnav scan: interrupted"
