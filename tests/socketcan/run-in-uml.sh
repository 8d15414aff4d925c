#!/bin/bash
# tests/socketcan/run-in-uml.sh [-m MEM] [-t SECONDS] [-i IFACES] CMD [ARGS...]
#
# Runs CMD inside a user-mode Linux kernel (Debian's user-mode-linux, 6.1um) that has
# SocketCAN, so that the project's SocketCAN paths run on a real kernel stack even where
# the host kernel has no CAN. The guest's root is this host's / through hostfs (read-write,
# as the caller: keep jobs inside their own folders); lo has a multicast route, and the
# vcan interfaces IFACES (comma-separated, default vcan0; a vcan may be called can0) are up.
# Same working directory and environment as the caller. CMD's stdout and stderr stream to
# ours; its exit status is ours (125: the guest failed or timed out). Ctrl-C, SIGTERM or
# the timeout stop the guest and leave nothing running.
# Needs (make socketcan-tools, part of make test, installs them): a UML kernel, kmod, iproute2
# (can-utils for the tests).
# This file is also the guest's init (PID 1): it sets the guest up, runs the job, powers off.
if [[ $$ == 1 ]]; then
  # ---- inside the guest. The kernel command line gives UMLJOB (the job folder on the host:
  # env, cwd, cmd as NUL-separated argv; we write rc), UMLMOD (modules root), UMLIFS.
  export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
  J="$UMLJOB"
  stty -onlcr 2>/dev/null                         # the console tty would turn \n into \r\n
  mount -t proc proc /proc
  mount -t sysfs sysfs /sys
  [[ -e /dev/null ]] || mount -t devtmpfs devtmpfs /dev
  mkdir -p /dev/pts /dev/shm
  mount -t devpts devpts /dev/pts
  mount -t tmpfs -o size=512m tmpfs /dev/shm
  mount -t tmpfs tmpfs /run                       # not the host's /run
  modprobe -a -d "$UMLMOD" vcan can-raw can-bcm || echo "uml-init: modprobe failed" >&2
  setup=$'link set lo up\nlink set lo multicast on\nroute add 224.0.0.0/4 dev lo'
  IFS=, read -r -a ifaces <<< "${UMLIFS:-vcan0}"
  for i in "${ifaces[@]}"; do setup+=$'\n'"link add dev $i type vcan"$'\n'"link set up $i"; done
  ip -batch - <<< "$setup" || echo "uml-init: ip setup failed" >&2
  rc=1
  if [[ -n $J && -f $J/cmd ]]; then
    . "$J/env"
    read -r cwd < "$J/cwd"; cd "$cwd" || cd /
    mapfile -d '' -t argv < "$J/cmd"
    "${argv[@]}" < /dev/null 2>&1 | cat           # a pipe, not the console tty
    rc=${PIPESTATUS[0]}
    echo "$rc" > "$J/rc"
  fi
  sync
  poweroff -f >/dev/null 2>&1 || echo o > /proc/sysrq-trigger
  exit 1
fi
# ---- on the host
set -u
SELF="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
MEM=1G; TMO=600; IFACES=vcan0
# The kernel: $UML_KERNEL, else the one tests/socketcan/fetch-uml.sh put in .venv/uml (make
# test does), else Debian's linux.uml; its modules beside it.
FETCHED="$(cd "$(dirname "$0")/../.." && pwd)/.venv/uml"
if [[ -n ${UML_KERNEL:-} ]]; then KERNEL=$UML_KERNEL; MODULES=${UML_MODULES:-/usr/lib/uml/modules}
elif [[ -x $FETCHED/linux.uml ]]; then KERNEL=$FETCHED/linux.uml; MODULES=$FETCHED/root/usr/lib/uml/modules
else KERNEL=linux.uml; MODULES=/usr/lib/uml/modules; fi
while getopts m:t:i: o; do case $o in m) MEM=$OPTARG;; t) TMO=$OPTARG;; i) IFACES=$OPTARG;; *) exit 2;; esac; done
shift $((OPTIND-1))
[[ $# -gt 0 ]] || { echo "usage: $0 [-m MEM] [-t SECONDS] [-i IFACES] CMD [ARGS...]" >&2; exit 2; }
for tool in "$KERNEL" modprobe ip; do
  command -v "$tool" >/dev/null || { echo "run-in-uml: $tool missing (make socketcan-tools)" >&2; exit 2; }
done
W=$(mktemp -d "${TMPDIR:-/tmp}/uml.XXXXXX")    # the job, the module link and UML's own dir
trap 'rm -rf "$W"' EXIT
mkdir -p "$W/modroot/lib" "$W/umldir" "$W/job"; ln -sfn "$MODULES" "$W/modroot/lib/modules"
J="$W/job"
export -p | grep -vE '^declare -x (UMLJOB|OLDPWD|PWD|SHLVL|_)=' > "$J/env"
pwd > "$J/cwd"; printf '%s\0' "$@" > "$J/cmd"
# The guest's memory is an unlinked file of size MEM in TMPDIR: a tmpfs.
TMPDIR=/dev/shm setsid timeout -k 10 "$TMO" "$KERNEL" mem="$MEM" rootfstype=hostfs rootflags=/ rw quiet loglevel=2 \
  init="$SELF" UMLJOB="$J" UMLMOD="$W/modroot" UMLIFS="$IFACES" uml_dir="$W/umldir" \
  con0=null,fd:1 con=null ssl=null ubd0=/dev/null < /dev/null 2> "$J/uml.stderr" &
GUEST=$!
# timeout runs in a session of its own, and the kernel makes one more for itself: on our
# signals both go, so Ctrl-C leaves nothing running. As KILL: the kernel can take a TERM as
# Ctrl-Alt-Del, which the guest's init (PID 1) ignores, and the job then ran on to its end
# (a fresh-clone CI run). The guest has nothing to save.
trap 'for g in $(pgrep -P "$GUEST") "$GUEST"; do kill -KILL -- -"$g" 2>/dev/null; done' INT TERM HUP
wait "$GUEST"; urc=$?
while (( urc > 128 )) && kill -0 "$GUEST" 2>/dev/null; do wait "$GUEST"; urc=$?; done  # a trapped signal
if [[ $urc != 0 ]]; then
  echo "run-in-uml: the guest ended with $urc (124: timeout after ${TMO} s, 137: stopped)" >&2
  cat "$J/uml.stderr" >&2
  exit 125
fi
rc=$(cat "$J/rc" 2>/dev/null || echo 125)
exit "$rc"
