"""The ideal stop (rig_sim/ideal.py) for a SIL config and for a HIL run's summary.

For a HIL run the plant is the emulator's, from its emulator.json (against the real rig:
the maker's model on the rig's curve, the model the emulator defaults to), and the
reference schedule and the initial speed are the run's.
"""

from __future__ import annotations

import functools

from abs_hil.config import ExperimentConfig, HilConfig
from firmware_protocol.contract import KMH
from rig_sim.config import RigConfig, ThresholdConfig
from rig_sim.ideal import ideal_stop
from rig_sim.plant import load_plant
from rig_sim.road import RoadSchedule, RoadSegment

from .config import ScenarioConfig, SilConfig, reference_tables


def sil_ideal_stop_m(cfg: SilConfig) -> float:
    # A sweep of the controller's parameters runs one scenario many times, and its ideal
    # stop (about 70 ms, most of a SIL run's summary) is the same each time: computed once
    # per process from what it depends on.
    return _sil_ideal_stop_m(cfg.plant.params, cfg.plant.duty_clamp, cfg.fidelity, cfg.scenario,
                             tuple(sorted(cfg.reference_slip.items())), cfg.controller.brake.max_torque_nm)


@functools.lru_cache(maxsize=256)
def _sil_ideal_stop_m(params_name: str, duty_clamp: float, fidelity: str, scenario: ScenarioConfig,
                      reference_slip: tuple, max_torque_nm: float) -> float:
    plant = load_plant(params_name)
    params = plant.params
    tables = reference_tables(reference_slip)
    paper = fidelity == "paper"
    full = max_torque_nm if paper else params.brake_torque_nm(duty_clamp)
    return ideal_stop(params, RoadSchedule(scenario.roads, plant.curve), scenario.initial_speed_mps,
                      lambda _t, road, speed: tables[road].slip_ref(speed), scenario.abs_min_speed_mps,
                      full, direct_brake=paper).distance_m


def hil_ideal_stop(cfg: HilConfig, plant: dict | None, initial_speed_mps: float) -> dict:
    """{'ideal_stop_distance_m', 'ideal_model'} for a HilConfig's experiment."""
    # Cached as the SIL's is: a gain sweep of the experiment brakes from the same speed on
    # the same plant each run, and this stop (about 40 ms) was a tenth of a run's summary.
    ex = cfg.experiment
    return dict(_hil_ideal_stop(tuple(sorted((plant or {}).items())), ex, initial_speed_mps))


@functools.lru_cache(maxsize=256)
def _hil_ideal_stop(plant_items: tuple, ex: ExperimentConfig, initial_speed_mps: float) -> dict:
    described = dict(plant_items)
    min_speed_kmh = described.pop("min_speed_kmh", ThresholdConfig().min_speed_kmh)
    rig = RigConfig(**described) if described else RigConfig()
    plant = load_plant(rig.params)
    params = plant.params
    roads = plant.curve(rig.road) if rig.road_after is None else RoadSchedule(
        (RoadSegment(rig.road, until_m=rig.road_change_after_m or 1e-9), RoadSegment(rig.road_after)), plant.curve)
    stop = ideal_stop(params, roads, initial_speed_mps,
                      lambda t, _road, _speed: ex.slip_ref_at(t),
                      min_speed_kmh * KMH, params.brake_torque_nm(rig.duty_clamp))
    return {"ideal_stop_distance_m": round(stop.distance_m, 3),
            "ideal_model": f"{rig.params} parameters, road {rig.road}"
                           + (f" then {rig.road_after} after {rig.road_change_after_m:g} m" if rig.road_after else "")
                           + f", duty clamp {rig.duty_clamp:g}"
                           + ("" if plant_items else " (no emulator: the model, not the rig)")}
