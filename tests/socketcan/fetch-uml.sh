#!/bin/bash
# tests/socketcan/fetch-uml.sh DEST — a user-mode Linux kernel that boots on this CPU, in DEST.
#
# Debian 12's user-mode-linux (6.1um) and Debian 13's (6.12um) cannot start a guest process
# on a host CPU with AVX-512 or AMX ("userspace - ptrace set fp regs failed, errno = 14":
# their FPU state buffer is smaller than the host's XSAVE area). Debian unstable's (7.x)
# sizes it from the host. This fetches that package and the C library it is built
# against with apt-get download (a private source list and cache in DEST: the system's apt
# setup is not touched), unpacks both into DEST/root, and points the kernel binary at that
# C library (patchelf), so that it runs beside the host's own. Idempotent.
set -euo pipefail
DEST=$(mkdir -p "$1" && cd "$1" && pwd)
[[ -x $DEST/linux.uml ]] && exit 0
PATCHELF=${PATCHELF:-$(command -v patchelf || echo "$(dirname "$0")/../../.venv/bin/patchelf")}
A=$DEST/apt
mkdir -p "$A/lists/partial" "$A/archives/partial" "$DEST/root"
echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] http://deb.debian.org/debian sid main" \
  > "$A/sources.list"
APT=(-qq -o Dir::Etc::SourceList="$A/sources.list" -o Dir::Etc::SourceParts=/dev/null
     -o Dir::State::Lists="$A/lists" -o Dir::Cache::Archives="$A/archives" -o Debug::NoLocking=1
     -o APT::Sandbox::User=root)
apt-get "${APT[@]}" update
(cd "$A" && apt-get "${APT[@]}" download user-mode-linux libc6)
for deb in "$A"/user-mode-linux_*.deb "$A"/libc6_*.deb; do dpkg -x "$deb" "$DEST/root"; done
LIB=$DEST/root/usr/lib/x86_64-linux-gnu
cp "$DEST/root/usr/bin/linux.uml" "$DEST/linux.uml.part"
"$PATCHELF" --set-interpreter "$LIB/ld-linux-x86-64.so.2" --set-rpath "$LIB" "$DEST/linux.uml.part"
mv "$DEST/linux.uml.part" "$DEST/linux.uml"
rm -rf "$A"
echo "fetch-uml: $(ls "$DEST/root/usr/lib/uml/modules") in $DEST"
