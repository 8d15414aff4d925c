"""rig_sim/c/replay.c against the Python it mirrors (rig_sim/fit.py simulate: ReplayModel,
its actuator and RigPhysics; and RigPhysics.step alone, which the emulator runs on): the
same angles and states, bit for bit, for plants and command streams
drawn by hypothesis (every request in every state, jittered times, speed resets, watchdog
gaps, the thresholds crossed), through ctypes as rig-sim fit runs it and through a driver
built with -fsanitize=address,undefined; warnings are errors."""

import dataclasses
import shutil
import struct
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_protocol.frames import BrakeCommand, Request
from rig_sim import fit, replay_c
from rig_sim.bus_record import BusRecord
from rig_sim.config import EmulatorConfig, ThresholdConfig
from rig_sim.physics import RigPhysics, RigState
from rig_sim.plant import load_plant
from rig_sim.replay_model import ReplayModel

gcc = shutil.which("gcc")
MAKER = load_plant("maker")


@st.composite
def plants(draw):
    """The maker set with every fitted parameter within +-30 % (the jump 0 to 1.5 N m)."""
    coords = np.array([draw(st.floats(0.7, 1.3)) for _ in fit.FITTED])
    coords[fit.JUMP_INDEX] = draw(st.sampled_from([0.0, draw(st.floats(0.0, 1.5))]))
    return fit.plant_with(MAKER, coords)


@st.composite
def records(draw):
    """A run as the bus could carry one: phases of one request each (every request, so every
    state's transitions), duties drawn around each phase's level, times a period apart give
    or take a realtime jitter and now and then a gap past the watchdog, a reply to most
    commands, the wheels' speeds set at some of them. Each phase's details come from a drawn
    seed: hypothesis draws the phases, not every command."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    # The identification's cycle (spin up, brake, full brake, stop) or any request at all
    # (request, commands at least and at most, brake duty and drive duty up to): a full brake
    # long enough for STOPPED (the smoothed signs bring the wheel to rest in about 2 s)
    cycle = [(Request.RESET, 1, 20, 0.0, 0.0), (Request.SPIN_UP, 200, 1500, 0.0, 0.9),
             (Request.BRAKE, 1, 1500, 0.6, 0.5), (Request.FULL_BRAKE, 1, 3500, 1.0, 0.0),
             (Request.RELEASE, 1, 20, 0.0, 0.0)]
    phases = []
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.booleans()):
            phases += [(r, draw(st.integers(lo, hi)), draw(st.floats(0.0, b)), draw(st.floats(0.0, d)) if d else 0.0)
                       for r, lo, hi, b, d in cycle]
        else:
            phases.append((draw(st.sampled_from(list(Request))), draw(st.integers(1, 600)), draw(st.floats(-0.1, 1.1)),
                           draw(st.floats(0.0, 1.0))))
    return record_from(phases, rng, draw(st.floats(3.0, 30.0)), draw(st.floats(0.5, 2.5)),
                       draw(st.floats(0.05, 1.0)), draw(st.integers(0, 5)))


def record_from(phases, rng, spin_up_kmh, min_speed_kmh, answered, n_resets):
    """The run of these phases (request, commands, brake duty, drive duty), its details from
    `rng`: duties about the phase's, times and gaps, which commands are answered (that
    share), and n_resets speed resets at random replies."""
    commands, times, t = [], [], 0.0
    for request, n, brake, drive in phases:
        gaps = np.where(rng.random(n) < 0.9, 0.001, rng.uniform(0.0, 0.003, n))
        gaps[rng.random(n) < 0.0001] = 0.06  # past the 50 ms watchdog
        for gap, b, d in zip(gaps, brake + rng.normal(0.0, 0.05, n), np.clip(drive + rng.normal(0.0, 0.05, n), 0, 1),
                             strict=True):
            t += float(gap)
            times.append(t)
            commands.append(BrakeCommand(request, 0, float(b), float(d)))
    n = len(commands)
    index = np.flatnonzero(rng.random(n) < answered)
    index = index if len(index) else np.array([n - 1])
    rec = BusRecord(path=None, program="brake_steps", spin_up_speed_kmh=spin_up_kmh,  # type: ignore[arg-type]
                    min_speed_kmh=min_speed_kmh, overspeed_kmh=85.0, command_t_s=np.array(times),
                    commands=tuple(commands), reply_index=index.astype(np.int64), wheel_counts=np.zeros(len(index)),
                    road_counts=np.zeros(len(index)))
    resets = {int(j): (float(rng.uniform(0, 250)), float(rng.uniform(0, 250)))
              for j in rng.choice(len(index), size=min(len(index), n_resets), replace=False)}
    return rec, resets


def _starts(rec, resets):
    index = np.array(sorted(resets), dtype=np.int64)
    return fit.Starts(index, np.zeros(len(index)), np.zeros(len(index)),
                      np.array([resets[j][0] for j in index]), np.array([resets[j][1] for j in index]))


def _python(plant, rec, resets):
    saved = replay_c._library, replay_c._why_not
    replay_c._library, replay_c._why_not = None, "the test's Python side"
    try:
        return fit.simulate(plant, rec, _starts(rec, resets))
    finally:
        replay_c._library, replay_c._why_not = saved


def _bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def test_the_c_replay_is_built_here():
    if gcc is None:
        pytest.skip("no C compiler (gcc) on this machine: rig-sim fit replays in Python")
    assert replay_c.engine() == "C"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plant=plants(), run=records())
def test_the_c_replay_gives_the_pythons_angles_bit_for_bit(plant, run):
    if replay_c.engine() != "C":
        pytest.skip(f"the C replay is not available here: {replay_c.engine()}")
    rec, resets = run
    c_wheel, c_road = fit.simulate(plant, rec, _starts(rec, resets))
    py_wheel, py_road = _python(plant, rec, resets)
    assert np.array_equal(_bits(c_wheel), _bits(py_wheel)) and np.array_equal(_bits(c_road), _bits(py_road))


@pytest.fixture(scope="module")
def sanitized_driver(tmp_path_factory, root):
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path_factory.mktemp("replay") / "replay_driver"
    built = subprocess.run([gcc, "-std=c11", "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                            "-ffp-contract=off", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                            f"-I{replay_c.C_DIR}", f"-I{replay_c.PROTOCOL_C_DIR}", "-o", str(exe),
                            str(root / "tests/c/replay_driver.c"), str(replay_c.C_DIR / "replay.c"), "-lm"],
                           capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    return exe


def _driver_input(plant, rec, resets) -> str:
    bound = replay_c.bind(ReplayModel(EmulatorConfig(thresholds=ThresholdConfig(rec.spin_up_speed_kmh,
                                                                                 rec.min_speed_kmh)), plant))
    fields = [name for name, _ in replay_c._Plant._fields_]
    values = [getattr(bound, f) for f in fields]
    head = [str(v) if f == "quantise" else float(v).hex() for f, v in zip(fields, values, strict=True)]
    lines = [" ".join(head), str(len(rec.commands))]
    lines += [f"{t.hex()} {int(c.request)} {c.brake_duty.hex()} {c.drive_duty.hex()}"
              for t, c in zip(rec.command_t_s.tolist(), rec.commands, strict=True)]
    lines.append(str(len(rec.reply_index)))
    for j, i in enumerate(rec.reply_index.tolist()):
        w, r = resets.get(j, (0.0, 0.0))
        lines.append(f"{i} {int(j in resets)} {float(w).hex()} {float(r).hex()}")
    return "\n".join(lines) + "\n"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(plant=plants(), run=records())
def test_the_replay_runs_clean_under_the_sanitizers_and_still_gives_the_pythons_angles(sanitized_driver, plant, run):
    rec, resets = run
    done = subprocess.run([str(sanitized_driver)], input=_driver_input(plant, rec, resets), capture_output=True,
                          text=True)
    assert done.returncode == 0 and not done.stderr, done.stderr[-2000:]
    rows = [line.split() for line in done.stdout.splitlines()]
    wheel = np.array([float.fromhex(a) for a, _ in rows]) / fit.RAD_PER_COUNT
    road = np.array([float.fromhex(b) for _, b in rows]) / fit.RAD_PER_COUNT
    py_wheel, py_road = _python(plant, rec, resets)
    assert np.array_equal(_bits(wheel - wheel[0]), _bits(py_wheel))
    assert np.array_equal(_bits(road - road[0]), _bits(py_road))


def test_a_whole_cycle_to_stopped_and_an_overspeed_trip_replay_alike():
    # The cycles drawn above seldom hold a full brake the 2 s the smoothed signs take to
    # stop the wheel: this one does, and then a reset above the trip speed trips it.
    if replay_c.engine() != "C":
        pytest.skip(f"the C replay is not available here: {replay_c.engine()}")
    phases = [(Request.RESET, 20, 0.0, 0.0), (Request.SPIN_UP, 1500, 0.0, 0.9), (Request.BRAKE, 1500, 0.6, 0.0),
              (Request.FULL_BRAKE, 4000, 1.0, 0.0), (Request.RESET, 20, 0.0, 0.0), (Request.SPIN_UP, 1000, 0.0, 1.0)]
    rec, _ = record_from(phases, np.random.default_rng(7), 10.0, 2.0, 0.5, 0)
    fw = ReplayModel(EmulatorConfig(thresholds=ThresholdConfig(10.0, 2.0)), MAKER)
    states = set()
    for t, cmd in zip(rec.command_t_s.tolist(), rec.commands, strict=True):
        fw.advance_to(t)
        states.add(fw.state.name)
        fw.on_command(cmd)
    assert {"SPIN_UP", "BRAKING", "FULL_BRAKE", "STOPPED"} <= states
    trip = {len(rec.reply_index) - 200: (260.0, 260.0)}  # above 2344 rpm: SAFE, latched
    for resets in ({}, trip):
        c_wheel, c_road = fit.simulate(MAKER, rec, _starts(rec, resets))
        py_wheel, py_road = _python(MAKER, rec, resets)
        assert np.array_equal(_bits(c_wheel), _bits(py_wheel)) and np.array_equal(_bits(c_road), _bits(py_road))


def test_the_plant_struct_has_the_c_headers_fields_in_its_order():
    header = (replay_c.C_DIR / "replay.h").read_text()
    body = header[header.index("typedef struct {"):header.index("} rig_replay_plant;")]
    import re
    declared = [n for line in body.splitlines() if not line.strip().startswith("/*")
                for n in re.findall(r"([a-z_0-9]+)\s*[,;]", line.split("/*")[0])]
    assert declared == [name for name, _ in replay_c._Plant._fields_]
    assert struct.calcsize("d") == 8


def _state_bits(physics: RigPhysics) -> bytes:
    return struct.pack("=5d", *dataclasses.astuple(physics.state))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plant=plants(), substeps=st.integers(1, 3),
       start=st.tuples(st.floats(0.0, 260.0), st.floats(0.0, 260.0), st.floats(0.0, 40.0), st.floats(-1e4, 1e4),
                       st.floats(-1e4, 1e4)),
       inputs=st.lists(st.tuples(st.floats(1e-6, 3e-3), st.floats(-5.0, 40.0),
                                 st.one_of(st.just(0.0), st.floats(0.0, 1.2))), min_size=1, max_size=300))
def test_the_emulators_c_physics_step_is_the_pythons_bit_for_bit(plant, substeps, start, inputs):
    """The emulator's physics runs on replay.c's step (rig_sim/hardware.py): from any state,
    for any step length, brake target and drive duty, the same five values to the last bit."""
    if replay_c.engine() != "C":
        pytest.skip(f"the C replay is not available here: {replay_c.engine()}")
    c, py = (RigPhysics(plant.params, plant.curve("rig"), plant.drive, substeps=substeps, engine=engine)
             for engine in ("c", "python"))
    assert (c.engine_used, py.engine_used) == ("C", "Python")
    for physics in (c, py):
        physics.state = RigState(*start)
    for h, brake_target_nm, drive_duty in inputs:
        c.step(h, brake_target_nm, drive_duty)
        py.step(h, brake_target_nm, drive_duty)
        assert _state_bits(c) == _state_bits(py), (c.state, py.state)


def test_a_road_that_is_not_the_rigs_curve_steps_in_python_and_says_why():
    physics = RigPhysics(MAKER.params, MAKER.curve("rig"), MAKER.drive, engine="c")
    expected = "C" if replay_c.engine() == "C" else f"Python ({replay_c.engine()[len('Python ('):-1]})"
    assert physics.engine_used == expected
    physics.road = MAKER.curve("burckhardt_wet_asphalt")  # a scenario's road change
    assert physics.engine_used == "Python (the road BurckhardtCurve is not the rig's own curve)"
    direct = RigPhysics(MAKER.params, MAKER.curve("rig"), MAKER.drive, engine="c", direct_brake=True)
    assert direct.engine_used == "Python (direct_brake has no C step)"
    with pytest.raises(ValueError, match="allowed python, c"):
        RigPhysics(MAKER.params, MAKER.curve("rig"), MAKER.drive, engine="fortran")
