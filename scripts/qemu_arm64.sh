#!/usr/bin/env bash
# arm64 emulation for `make image-test-arm64` on an amd64 Debian 12 machine (as root), run by .ci/run:
#
#   bash scripts/qemu_arm64.sh
#
# Debian 12's own qemu-user-static (7.2) segfaults running the image's arm64 Python; the one of
# bookworm-backports (10.0) works. So: bookworm-backports is added as an apt source (the same
# mirror and keyring as the machine's bookworm source), qemu-user-static is installed from it with
# binfmt-support, binfmt_misc is mounted when it is not, and the aarch64 interpreter is registered
# with the fix-binary flag (the kernel opens the emulator at registration, so it also runs inside
# containers, where /usr/bin/qemu-aarch64-static does not exist). Does nothing when a qemu of
# version 8 or newer is already registered for aarch64.
set -euo pipefail
say() { echo "qemu_arm64.sh: $*" >&2; }
die() { say "$*"; exit 1; }
BINFMT=/proc/sys/fs/binfmt_misc
MIN_MAJOR=8

qemu_major() { qemu-aarch64-static --version 2>/dev/null | sed -n 's/^qemu-aarch64 version \([0-9]*\).*/\1/p' | head -n1; }
registered() { [ -f "$BINFMT/qemu-aarch64" ] && grep -q '^enabled' "$BINFMT/qemu-aarch64" && grep -q 'flags:.*F' "$BINFMT/qemu-aarch64"; }

[ "$(dpkg --print-architecture)" = amd64 ] || die "this sets up arm64 emulation on amd64; this machine is $(dpkg --print-architecture)"
if registered && [ "$(qemu_major || echo 0)" -ge "$MIN_MAJOR" ] 2>/dev/null; then
  say "qemu-aarch64 $(qemu_major) already registered"
  exit 0
fi
[ "$(id -u)" = 0 ] || die "needs root (apt-get, mount, binfmt_misc)"

if [ "$(qemu_major || echo 0)" -lt "$MIN_MAJOR" ] 2>/dev/null || ! command -v update-binfmts >/dev/null; then
  # the mirror and keyring of the machine's bookworm source (deb822 .sources, else one-line .list)
  mirror=$(cat /etc/apt/sources.list.d/*.sources 2>/dev/null | awk '$1 == "URIs:" && $2 !~ /security/ {print $2; exit}')
  if [ -z "$mirror" ]; then
    mirror=$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null \
      | awk '$1 == "deb" && $0 ~ / bookworm / && $0 !~ /security/ {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}')
  fi
  [ -n "$mirror" ] || die "no bookworm apt source found to take the mirror from"
  keyring=/usr/share/keyrings/debian-archive-keyring.gpg
  if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' "$mirror" "$keyring" \
      > /etc/apt/sources.list.d/bookworm-backports.sources
    say "added bookworm-backports from $mirror"
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq -t bookworm-backports qemu-user-static binfmt-support >/dev/null
  [ "$(qemu_major || echo 0)" -ge "$MIN_MAJOR" ] || die "qemu-user-static is $(qemu-aarch64-static --version | head -n1), need $MIN_MAJOR or newer"
fi

[ -f "$BINFMT/register" ] || mount -t binfmt_misc binfmt_misc "$BINFMT" || die "cannot mount binfmt_misc on $BINFMT"
# an old registration (another interpreter, or without fix-binary) is replaced
if [ -f "$BINFMT/qemu-aarch64" ] && ! registered; then echo -1 > "$BINFMT/qemu-aarch64"; fi
if [ -f "$BINFMT/qemu-aarch64" ] && ! grep -q 'interpreter /usr/bin/qemu-aarch64-static' "$BINFMT/qemu-aarch64"; then
  echo -1 > "$BINFMT/qemu-aarch64"
fi
if [ ! -f "$BINFMT/qemu-aarch64" ]; then
  # ELF 64-bit little-endian, machine 183 (aarch64); flags F (fix binary), P (keep argv[0]), C (credentials)
  magic='\x7fELF\x02\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\xb7\x00'
  mask='\xff\xff\xff\xff\xff\xff\xff\x00\xff\xff\xff\xff\xff\xff\xff\xff\xfe\xff\xff\xff'
  echo ":qemu-aarch64:M::$magic:$mask:/usr/bin/qemu-aarch64-static:FPC" > "$BINFMT/register"
fi
registered || die "qemu-aarch64 did not register with binfmt_misc ($(cat "$BINFMT/qemu-aarch64" 2>/dev/null | tr '\n' ' '))"
say "qemu-aarch64 $(qemu_major) registered (fix-binary) in $BINFMT"
