"""The HIL run's config file (configs/hil.yaml, vcan0.yaml, rig.yaml); defaults = `abs-hil run`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from abs_hil.control.brake_map import BrakeMap
from abs_hil.control.controller import ControllerConfig, NFFCConfig
from abs_hil.control.estimator import EstimatorConfig
from abs_hil.control.lag import LagCompensation
from abs_hil.control.learning import LearningRates
from abs_hil.endings import ENDINGS
from firmware_protocol.bus import BusConfig
from firmware_protocol.contract import (
    CONTROLLER_MAX_MISSED_REPLIES,
    KMH,
    MIN_SPEED_KMH,
    OVERSPEED_TRIP_RPM,
    PERIOD_S,
    RPM,
    SPIN_UP_SPEED_KMH,
    STATUS_TIMEOUT_S,
    check_speed_thresholds,
)
from firmware_protocol.identification import EXPERIMENTS
from firmware_protocol.realtime import RealtimeConfig
from firmware_protocol.run_files import RUN_CONFIG
from firmware_protocol.yamlconfig import build, check_range, load_yaml, merged, with_sets

LOCKSTEP_REPLY_TIMEOUT_S = 0.5  # no wall-clock deadline in lockstep; only a peer that is gone


@dataclass(frozen=True)
class Expectations:
    result: str | None = None                  # the run's ending (abs_hil/endings.py): STOPPED, FAULT, ...
    slip_rms_max: float | None = None          # every reference phase's slip RMS error (second half)
    slip_rms_max_by_phase: dict[str, float] = field(default_factory=dict)  # by phase name, over slip_rms_max
    pd_share_max: float | None = None          # every phase's share of the PD part, sum|tau_c| / sum|tau|
    chatter_max_nm: float | None = None        # every phase's chatter
    stop_ratio_max: float | None = None        # stop distance over the ideal stop
    missed_per_1000_max: float | None = None   # deadlines the clock skipped (missed_cycles), per 1000 cycles
    faults_allowed: tuple[str, ...] | None = None  # fault kinds the run may end in (None: not checked)

    def __post_init__(self) -> None:
        if self.result is not None and self.result not in ENDINGS:
            raise ValueError(f"expect.result: {self.result!r} is not an ending, allowed: {', '.join(ENDINGS)}")
        for name in ("slip_rms_max", "pd_share_max", "chatter_max_nm", "stop_ratio_max", "missed_per_1000_max"):
            value = getattr(self, name)
            if value is not None:
                check_range(name, value, 0.0)
        for phase, bound in self.slip_rms_max_by_phase.items():
            check_range(f"slip_rms_max_by_phase.{phase}", bound, 0.0)

    @property
    def empty(self) -> bool:
        return self == Expectations()


@dataclass(frozen=True)
class ExperimentConfig:
    """The paper's rig experiment (§3.2): spin up, ABS with a reference step, full brake, stop."""
    spin_up_speed_kmh: float = SPIN_UP_SPEED_KMH  # must be the firmware's (RigThresholds, checked)
    min_speed_kmh: float = MIN_SPEED_KMH
    overspeed_kmh: float = 85.0           # the controller's own trip, below the rig's (OVERSPEED_TRIP_RPM)
    drive_duty: float = 1.0
    slip_ref: float = 0.10                # reference at brake start ("wet asphalt") ...
    slip_ref_stepped: float = 0.1875      # ... stepped up to the rig curve's peak ("dry")
    step_after_s: float = 0.6             # after this long in ABS
    max_duration_s: float = 60.0          # a run that has not stopped by then is a fault
    repeat: bool = False                  # start over after STOPPED (benchmarks)
    # "abs": the slip controller brakes. An identification experiment's name
    # (abs_hil/safety/programs.py, `abs-hil identify`): its program drives and brakes instead.
    program: str = "abs"
    descents: int = 1                     # spin-ups and descents in one run (an identification program's)

    def __post_init__(self) -> None:
        check_speed_thresholds(self.spin_up_speed_kmh, self.min_speed_kmh)
        if self.program != "abs" and self.program not in EXPERIMENTS:
            raise ValueError(f"program={self.program!r} unknown, allowed: abs, {', '.join(EXPERIMENTS)}")
        check_range("descents", self.descents, 1, 100)
        if self.overspeed_kmh <= self.spin_up_speed_kmh:
            raise ValueError(f"overspeed_kmh={self.overspeed_kmh:g} must be above "
                             f"spin_up_speed_kmh={self.spin_up_speed_kmh:g}")
        check_range("drive_duty", self.drive_duty, 0.0, 1.0)
        check_range("slip_ref", self.slip_ref, 0.0, 1.0, low_open=True)
        check_range("slip_ref_stepped", self.slip_ref_stepped, 0.0, 1.0, low_open=True)
        check_range("step_after_s", self.step_after_s, 0.0)
        check_range("max_duration_s", self.max_duration_s, 0.0, 86400.0, low_open=True)

    def slip_ref_at(self, braking_s: float) -> float:
        """The reference slip braking_s into ABS: the paper's step (§3.2), its one home."""
        return self.slip_ref if braking_s < self.step_after_s else self.slip_ref_stepped


# The sections of the emulator's own config (rig-sim's: configs/emulator.yaml) that a HIL
# config's `emulator:` takes beside the launch keys; tests/test_set_option.py holds them to
# rig_sim.config.EmulatorConfig's fields (abs_hil does not import the emulator).
EMULATOR_SECTIONS = ("rig", "thresholds", "faults")
EMULATOR_SCALARS = ("clock", "firmware")  # its top-level keys the HIL config's `emulator:` takes too
FIRMWARES = ("c", "python")  # rig-sim's firmware cores (rig_sim.config.EmulatorConfig.firmware)


@dataclass(frozen=True)
class EmulatorLaunch:
    """The emulator `abs-hil` starts: how it is launched, and its own config. Its sections
    (EMULATOR_SECTIONS, rig-sim's keys) are taken over those of the file `config` names,
    key by key; `clock` is the run's, the loop's and the emulator's alike (load() says the
    precedence)."""
    start: bool = True                    # start rig-sim as a child process (not for the real rig)
    config: str | None = None             # its config file (default: rig-sim's built-in defaults)
    clock: Literal["realtime", "lockstep"] = "realtime"
    # The firmware core it runs: c (firmware/core/, the code a rig runs) or python, its twin.
    firmware: Literal["c", "python"] = "c"
    # SCHED_FIFO for the emulator, best effort (0: normal). At 1, the lowest real-time
    # priority, the loop's wake-up cannot preempt the emulator inside its reply's sendto:
    # its reply latency p99 fell to well under half, and both use less CPU (docs/results.md).
    fifo_priority: int = 1
    cpu: int | None = None                # pin the emulator to this CPU
    # Lockstep: how long the loop waits for a reply before it counts as lost. The in-process
    # experiment answers inside send(), so there a reply that is not back at once never comes.
    lockstep_reply_timeout_s: float = LOCKSTEP_REPLY_TIMEOUT_S
    # rig-sim's own sections, checked by its schema when the run starts (before anything is sent)
    rig: dict[str, Any] = field(default_factory=dict)
    thresholds: dict[str, Any] = field(default_factory=dict)
    faults: dict[str, Any] = field(default_factory=dict)

    REFUSED_KEYS: ClassVar[dict[str, str]] = {
        "bus": "the emulator joins the run's own bus, the HIL config's bus: (bus.interface, bus.channel, "
               "bus.port); it has none of its own"}

    def __post_init__(self) -> None:
        check_range("fifo_priority", self.fifo_priority, 0, 99)
        check_range("lockstep_reply_timeout_s", self.lockstep_reply_timeout_s, 0.0, 60.0, low_open=True)

    def emulator_data(self) -> dict[str, Any]:
        """The emulator's own config as rig-sim reads it (no bus: abs-hil gives it the run's)."""
        sections = {name: getattr(self, name) for name in EMULATOR_SECTIONS if getattr(self, name)}
        return {"clock": self.clock, "firmware": self.firmware, **sections}


@dataclass(frozen=True)
class SafetyConfig:
    require_arm: bool = False             # the real rig: nothing is sent without --arm
    max_missed_replies: int = CONTROLLER_MAX_MISSED_REPLIES
    max_overruns: int = 25                # cycles in a row that overran before the run is stopped
    status_timeout_s: float = STATUS_TIMEOUT_S
    min_reply_share: float = 0.2          # of the last 500 cycles with a usable reply; below: fault

    def __post_init__(self) -> None:
        check_range("max_missed_replies", self.max_missed_replies, 1, 1000)
        check_range("min_reply_share", self.min_reply_share, 0.0, 1.0)
        check_range("max_overruns", self.max_overruns, 1, 1000)
        check_range("status_timeout_s", self.status_timeout_s, 0.011, 10.0)


# The emulator's default rig is the maker's model: its brake dead zone is b's zero.
_MAKER_BRAKE = BrakeMap(dead_zone_duty=6.21 / 15.24)
# The rig's tuning (docs/model.md, "The controller on the rig"; swept with abs-hil campaign,
# configs/campaigns/hil_tuning.yaml): the paper's law and network, with the brake's 48 ms
# lag compensated, de/dt from the speed estimator, a slip-velocity error, wider error MFs
# and a wider boundary layer (33) of the learning law.
_HIL_CONTROLLER = ControllerConfig(
    kd_nms=0.4, brake=_MAKER_BRAKE, error_rate_from="estimator", error_speed_scale_mps=19.444,  # 70 km/h
    lag_compensation=LagCompensation(actuator_lag_s=0.048, closed_lag_s=0.024),
    nffc=NFFCConfig(widths_error=(0.03, 0.03, 0.03), learning=LearningRates(weight_rate=200.0, delta=6.0)))


@dataclass(frozen=True)
class HilConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    emulator: EmulatorLaunch = field(default_factory=EmulatorLaunch)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    controller: ControllerConfig = _HIL_CONTROLLER
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    status_line: bool = True
    expect: Expectations = field(default_factory=Expectations)  # the run's pass or fail (analysis/verdict.py)

    def __post_init__(self) -> None:
        r2 = self.estimator.road_radius_m
        # The controller enforces the rig's limits too: its overspeed below the hardware trip.
        trip_radps = OVERSPEED_TRIP_RPM * RPM
        if self.experiment.overspeed_kmh * KMH / r2 > trip_radps + 1e-9:
            raise ValueError(f"experiment.overspeed_kmh={self.experiment.overspeed_kmh:g} is above the rig's "
                             f"{OVERSPEED_TRIP_RPM:g} rpm trip ({trip_radps * r2 / KMH:.1f} km/h)")

    @property
    def period_s(self) -> float:
        return PERIOD_S


def load(path: str | None, sets: Sequence[tuple[str, Any]] = ()) -> HilConfig:
    """A command's config: the HIL config file (None: the built-in one) with --set, its
    `emulator:` over the emulator's file that `emulator.config` names. Precedence, first
    wins: --set, the HIL config's keys, that file's keys, rig-sim's defaults; the file's
    `clock` and `firmware` too (the run's clock), and its `bus` never (the run's bus is the HIL config's)."""
    source = (str(path) if path else "the built-in config") + (" with --set" if sets else "")
    return build(HilConfig, with_emulator_file(with_sets(load_yaml(path) if path else {}, sets, source)), source)


def with_emulator_file(data: dict[str, Any]) -> dict[str, Any]:
    """A HIL config's data with its `emulator:` over the keys of the emulator's file that
    `emulator.config` names (its sections and its clock; not its bus)."""
    section = data.get("emulator")
    if not (isinstance(section, dict) and isinstance(section.get("config"), str)):
        return data
    own = load_yaml(section["config"])
    named = {k: v for k, v in own.items() if k in EMULATOR_SECTIONS or k in EMULATOR_SCALARS}
    return {**data, "emulator": merged(named, section)}




def load_run_config(run_dir: Path) -> HilConfig:
    """A run's recorded config as it ran: the emulator's file already merged into it."""
    path = run_dir / RUN_CONFIG
    return build(HilConfig, load_yaml(path), str(path))
