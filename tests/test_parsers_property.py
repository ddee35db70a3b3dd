"""Property-based tests (hypothesis) of the text parsers: waypoint and start strings, fault
specs, TUM trajectories. Each input either parses to the values it spells or raises
BadInputError naming its flag or file, never another exception."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maps.errors import BadInputError
from sim.commands.flight import parse_floats, parse_waypoints
from sim.faults import FAULTS, FaultSpec, parse_fault
from sim.trajectory import read_tum

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
junk = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=40)
SETTINGS = settings(max_examples=150, deadline=None)


@SETTINGS
@given(st.lists(finite, min_size=2, max_size=3))
def test_start_strings_round_trip(values):
    text = ",".join(repr(v) for v in values)
    assert parse_floats(text, "--start", 2, 3) == tuple(values)


@pytest.mark.parametrize("text", ["1 2,7.5", "1,7 .5", "1_0,7.5", "1,,2"])
def test_a_space_or_underscore_inside_a_number_is_refused(text):
    # '1 2,7.5' had been read as (12, 7.5): a start 11 m from the one the user meant
    with pytest.raises(BadInputError, match="--start: .* is not a comma-separated list"):
        parse_floats(text, "--start", 2, 3)


def test_spaces_around_the_numbers_are_allowed():
    assert parse_floats(" 1 , 7.5 ", "--start", 2, 3) == (1.0, 7.5)


@SETTINGS
@given(junk)
def test_any_start_string_parses_or_raises_bad_input(text):
    try:
        vals = parse_floats(text, "--start", 2, 3)
    except BadInputError as exc:
        assert str(exc).startswith("--start:")
        return
    assert 2 <= len(vals) <= 3 and all(math.isfinite(v) for v in vals)


@SETTINGS
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=6))
def test_waypoint_strings_round_trip(points):
    text = " ".join(",".join(repr(v) for v in p) for p in points)
    np.testing.assert_array_equal(parse_waypoints(text), np.array(points))


@SETTINGS
@given(junk)
def test_any_waypoint_string_parses_or_raises_bad_input(text):
    try:
        wp = parse_waypoints(text)
    except BadInputError as exc:
        assert str(exc).startswith("--waypoints:")
        return
    assert wp.ndim == 2 and wp.shape[1] == 3 and np.all(np.isfinite(wp))


times = st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_infinity=False)


@SETTINGS
@given(st.sampled_from(sorted(FAULTS)), times, times)
def test_fault_specs_round_trip_or_reject_empty_windows(name, t0, t1):
    text = f"{name}@{t0!r}-{t1!r}"
    if t1 > t0:
        assert parse_fault(text) == FaultSpec(name, t0, t1)
    else:
        with pytest.raises(BadInputError, match="T1 must be later"):
            parse_fault(text)


@SETTINGS
@given(junk)
def test_any_fault_string_parses_or_raises_bad_input(text):
    try:
        spec = parse_fault(text)
    except BadInputError as exc:
        assert str(exc).startswith("--fault:")
        return
    assert spec.name in FAULTS and 0.0 <= spec.t0_s < spec.t1_s


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(st.lists(finite, min_size=8, max_size=8), min_size=1, max_size=5))
def test_tum_rows_round_trip(tmp_path, rows):
    p = tmp_path / "t.tum"
    p.write_text("# t x y z qx qy qz qw\n" + "\n".join(" ".join(repr(v) for v in r) for r in rows))
    tr = read_tum(p)
    a = np.array(rows)
    np.testing.assert_array_equal(tr.t, a[:, 0])
    np.testing.assert_array_equal(tr.position, a[:, 1:4])
    np.testing.assert_array_equal(tr.quaternion, a[:, 4:8])


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.one_of(junk, st.binary(max_size=80)))
def test_any_tum_file_parses_or_raises_bad_input(tmp_path, content):
    p = tmp_path / "x.tum"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content)
    try:
        tr = read_tum(p)
    except BadInputError as exc:
        assert str(p) in str(exc)
        return
    assert tr.position.shape[1] == 3 and tr.quaternion.shape[1] == 4
