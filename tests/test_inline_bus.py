"""The in-process experiment's bus: a frame reaches the other end before send() returns."""

import can

from sil_harness.inline_bus import InlineBus


def test_a_frame_reaches_the_peers_callback_before_send_returns_and_never_the_sender():
    controller, rig = InlineBus("t-callback"), InlineBus("t-callback")
    got = []
    rig.on_message = lambda msg: (got.append(msg.arbitration_id),
                                  rig.send(can.Message(arbitration_id=0x101, is_extended_id=False)))
    controller.send(can.Message(arbitration_id=0x100, is_extended_id=False))
    assert got == [0x100]
    assert controller.recv(0).arbitration_id == 0x101  # the answer, queued for the loop
    assert controller.recv(0) is None and rig.recv(0) is None
    controller.shutdown()
    rig.shutdown()


def test_buses_on_other_channels_do_not_hear_each_other():
    a, b = InlineBus("t-a"), InlineBus("t-b")
    a.send(can.Message(arbitration_id=0x100, is_extended_id=False))
    assert b.recv(0) is None
    a.shutdown()
    b.shutdown()


def test_it_is_opened_by_name_as_a_python_can_interface():
    with can.Bus(interface="abs_hil_inline", channel="t-name") as bus:
        assert isinstance(bus, InlineBus)


def test_the_plugins_entry_point_is_the_name_the_arm_gate_knows_as_host_local():
    from importlib.metadata import entry_points

    from firmware_protocol.bus import HOST_LOCAL_INTERFACES, INLINE_INTERFACE
    names = {e.name for e in entry_points(group="can.interface") if e.value.startswith("sil_harness.")}
    assert names == {INLINE_INTERFACE} and INLINE_INTERFACE in HOST_LOCAL_INTERFACES


def test_it_receives_through_python_cans_recv_so_filters_apply_and_an_endless_wait_is_refused():
    import pytest
    a, b = InlineBus("t-filters"), InlineBus("t-filters")
    b.set_filters([{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
    for frame_id in (0x100, 0x101):
        a.send(can.Message(arbitration_id=frame_id, is_extended_id=False))
    assert b.recv(0.01).arbitration_id == 0x101 and b.recv(0) is None  # 0x100 filtered out by BusABC.recv
    with pytest.raises(can.CanOperationError, match="nothing queued"):
        b.recv()  # no timeout, one thread: nothing could ever arrive
    a.shutdown()
    b.shutdown()
