#!/bin/bash
# tests/socketcan/guest_suite.sh OUT — the SocketCAN scenarios of tests/test_socketcan.py, in
# one go so that one guest boot serves them all. Needs vcan0, vcan1 and a vcan called can0
# (run-in-uml.sh -i vcan0,vcan1,can0 makes them), can-utils and the project's .venv.
# Each scenario writes into OUT/<name>/; the tests read what it left there. No assertions
# here: this only runs things and records their exit codes.
set -u
OUT=$1
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
BIN=${ABS_HIL_BIN:-$ROOT/.venv/bin}
cd "$ROOT"
mkdir -p "$OUT"
stamp() { date +%s.%N; }
quietly_stop() { kill -INT "$@" 2>/dev/null; wait "$@" 2>/dev/null; }

# 1. The lockstep experiment on vcan0, recorded by candump; meanwhile a realtime emulator on
#    vcan1 (to show the two buses apart) and candump there. candump gets an 8 MB socket
#    buffer: the lockstep loop sends as fast as the guest's one CPU allows, and with the
#    default buffer a candump held off that CPU for a moment lost 40 frames of 19 000
#    (so it also runs at a higher priority than the run it records).
d=$OUT/vcan0; mkdir -p "$d"
t0=$(stamp)
nice -n -10 candump -L -r 8388608 vcan0 > "$d/candump.log" & dump0=$!
nice -n -10 candump -L -r 8388608 vcan1 > "$d/vcan1.candump.log" & dump1=$!
"$BIN/rig-sim" --interface socketcan --channel vcan1 --out "$d/vcan1-emulator" > "$d/vcan1-emulator.log" 2>&1 & emu1=$!
sleep 1
"$BIN/abs-hil" run --config configs/vcan0.yaml --clock lockstep --quiet --rerun off --out "$d/run" \
  > "$d/stdout.txt" 2> "$d/stderr.txt"; echo $? > "$d/rc"
sleep 0.2
kill -TERM "$emu1"; wait "$emu1"; echo $? > "$d/vcan1-emulator.rc"
quietly_stop "$dump0" "$dump1"
echo "$t0 $(stamp)" > "$d/wall"

# 2. The real rig's config on a vcan called can0. Unarmed, neither `run` nor `soak` sends a
#    frame (a second listener, candump, records nothing); armed with --clock lockstep it is
#    refused (exit 2) and sends nothing either. Armed, in realtime, against an emulator set up
#    as the real rig (duty clamp 0.7, manual params): the loop talks on can0 and, whatever
#    ends it in this guest, ends with the safe command. Then the same controller settings on
#    vcan0 (a vcan: no arming needed, so lockstep is allowed) against that emulator, braking
#    to STOPPED, to show the 0.7 clamp held by both sides.
d=$OUT/rig; mkdir -p "$d"
t0=$(stamp)
sed -e 's/^  params: maker /  params: manual /' -e 's/^  duty_clamp: 1.0 /  duty_clamp: 0.7 /' \
  configs/emulator.yaml > "$d/emulator.yaml"
sed -e 's/^  channel: can0$/  channel: vcan0/' -e 's/^  require_arm: true$/  require_arm: false/' \
  configs/rig.yaml > "$d/rig-on-vcan0.yaml"
nice -n -10 candump -L -r 8388608 can0 > "$d/noarm.candump.log" & dump=$!
sleep 0.3
"$BIN/abs-hil" run --config configs/rig.yaml --out "$d/noarm" > "$d/noarm.stdout.txt" 2> "$d/noarm.stderr.txt"
echo $? > "$d/noarm.rc"
"$BIN/abs-hil" soak --minutes 0.2 --config configs/rig.yaml --out "$d/noarm-soak" \
  > "$d/noarm-soak.stdout.txt" 2> "$d/noarm-soak.stderr.txt"; echo $? > "$d/noarm-soak.rc"
"$BIN/abs-hil" run --config configs/rig.yaml --arm --clock lockstep --out "$d/armed-lockstep" \
  > "$d/armed-lockstep.stdout.txt" 2> "$d/armed-lockstep.stderr.txt"; echo $? > "$d/armed-lockstep.rc"
sleep 0.3
quietly_stop "$dump"
nice -n -10 candump -L -r 8388608 can0 > "$d/armed.candump.log" & dump=$!
"$BIN/rig-sim" --config "$d/emulator.yaml" --interface socketcan --channel can0 --out "$d/armed-emulator" \
  > "$d/armed-emulator.log" 2>&1 & emu=$!
sleep 1
sed -e 's/^  max_duration_s: 60.0$/  max_duration_s: 3.0/' configs/rig.yaml > "$d/rig-short.yaml"
"$BIN/abs-hil" run --config "$d/rig-short.yaml" --arm --quiet --rerun off --out "$d/armed" \
  > "$d/armed.stdout.txt" 2> "$d/armed.stderr.txt"; echo $? > "$d/armed.rc"
sleep 0.2
kill -TERM "$emu"; wait "$emu"
quietly_stop "$dump"
nice -n -10 candump -L -r 8388608 vcan0 > "$d/candump.log" & dump=$!
"$BIN/rig-sim" --config "$d/emulator.yaml" --interface socketcan --channel vcan0 --clock lockstep --out "$d/emulator" \
  > "$d/emulator.log" 2>&1 & emu=$!
sleep 1
"$BIN/abs-hil" run --config "$d/rig-on-vcan0.yaml" --clock lockstep --quiet --rerun off --out "$d/run" \
  > "$d/stdout.txt" 2> "$d/stderr.txt"; echo $? > "$d/rc"
kill -TERM "$emu"; wait "$emu"; echo $? > "$d/emulator.rc"
quietly_stop "$dump"
echo "$t0 $(stamp)" > "$d/wall"

# 3. can-utils as third-party peers on vcan0, the whole lockstep run long: cangen floods
#    random 29-bit frames and a foreign 11-bit ID; cansend injects corrupted WheelEncoders
#    and foreign frames mid-run.
d=$OUT/traffic; mkdir -p "$d"
t0=$(stamp)
"$BIN/abs-hil" run --config configs/vcan0.yaml --clock lockstep --quiet --rerun off --out "$d/run" \
  > "$d/stdout.txt" 2> "$d/stderr.txt" & run=$!
cangen vcan0 -e -I r -L r -D r -g 4 & gen1=$!
cangen vcan0 -I 7F0 -L 8 -D r -g 9 & gen2=$!
# mid-run: once the loop has started (its start line), a few seconds into the braking run
for _ in $(seq 300); do grep -q "^abs-hil: " "$d/stderr.txt" 2>/dev/null && break; sleep 0.1; done
sleep 3
for n in 1 2 3; do
  cansend vcan0 101#DEADBEEF00C0FFEE    # WheelEncoders with a wrong CRC
  cansend vcan0 7F1#0102                 # an ID the contract does not have
  sleep 0.5
done
echo 3 > "$d/injected_each"
wait "$run"; echo $? > "$d/rc"
quietly_stop "$gen1" "$gen2"
echo "$t0 $(stamp)" > "$d/wall"

# 4. A short realtime run: only that the loop starts, talks and stops cleanly (a 1 ms loop
#    does not hold in this guest: every syscall is trapped).
d=$OUT/realtime; mkdir -p "$d"
t0=$(stamp)
sed -e 's/^  max_duration_s: 60.0$/  max_duration_s: 2.0/' configs/vcan0.yaml > "$d/vcan0-short.yaml"
"$BIN/abs-hil" run --config "$d/vcan0-short.yaml" --quiet --rerun off --out "$d/run" \
  > "$d/stdout.txt" 2> "$d/stderr.txt"; echo $? > "$d/rc"
pgrep -f "rig-sim.*$d/run" > "$d/left_running" || true
echo "$t0 $(stamp)" > "$d/wall"

# 5. An error inside the loop mid-brake: the bus's send raises once (ENOBUFS, injected into the
#    controller's process by tests/inject.py) in a lockstep run on vcan0. candump, a second
#    listener, records what reached the bus after it; the emulator records what it took.
d=$OUT/send-error; mkdir -p "$d"
t0=$(stamp)
nice -n -10 candump -L -r 8388608 vcan0 > "$d/candump.log" & dump=$!
"$BIN/rig-sim" --interface socketcan --channel vcan0 --clock lockstep --out "$d/emulator" \
  > "$d/emulator.log" 2>&1 & emu=$!
sleep 1
"$BIN/python" tests/inject.py send-error:300 -- run --config configs/vcan0.yaml --clock lockstep \
  --set emulator.start=false --quiet --rerun off --out "$d/run" > "$d/stdout.txt" 2> "$d/stderr.txt"; echo $? > "$d/rc"
sleep 0.2
kill -TERM "$emu"; wait "$emu"; echo $? > "$d/emulator.rc"
quietly_stop "$dump"
echo "$t0 $(stamp)" > "$d/wall"
