import pytest

from rig_sim.road import RoadSchedule, RoadSegment


def test_roads_change_by_time():
    sched = RoadSchedule((RoadSegment("rough_ice", until_s=0.25), RoadSegment("dry_asphalt")))
    assert sched.update(0.249, 100.0) == 0
    assert sched.update(0.25, 0.0) == 1
    assert sched.road == "dry_asphalt"


def test_roads_change_by_travelled_distance():
    sched = RoadSchedule((RoadSegment("compact_snow", until_m=5.0), RoadSegment("rig", until_m=9.0),
                          RoadSegment("dry_asphalt")))
    assert sched.update(10.0, 4.99) == 0
    assert sched.update(10.0, 9.5) == 2  # passes a whole segment in one period if it must


def test_a_segment_ends_one_way_only():
    with pytest.raises(ValueError, match="not both"):
        RoadSegment("rig", until_s=1.0, until_m=2.0)
