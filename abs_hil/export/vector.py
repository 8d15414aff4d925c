"""can.log as Vector BLF or ASC, through python-can's own writers (what CANalyzer, CANoe
and python-can's LogReader open). ASC stores times relative to its first frame, to the
microsecond; BLF stores them absolute, to the nanosecond."""

from __future__ import annotations

from pathlib import Path

from abs_hil.records.run_folder import RunFolder


def _messages(run: RunFolder) -> list:
    import can
    f = run.frames
    return [can.Message(timestamp=float(f.t_unix_s[i]), arbitration_id=int(f.frame_id[i]),
                        is_extended_id=bool(f.is_extended[i]), dlc=int(f.dlc[i]),
                        data=bytes(f.data[i, :int(f.dlc[i])]), is_rx=bool(f.is_rx[i]), channel=1)
            for i in range(len(f))]


def _write(writer_type: str, run: RunFolder, out: Path) -> None:
    import can
    writer = getattr(can, writer_type)(str(out))
    try:
        for msg in _messages(run):
            writer.on_message_received(msg)
    finally:
        writer.stop()


def write_blf(run: RunFolder, out: Path) -> None:
    _write("BLFWriter", run, out)


def write_asc(run: RunFolder, out: Path) -> None:
    _write("ASCWriter", run, out)
