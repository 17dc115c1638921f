#!/usr/bin/env bash
# A local Debian bookworm + python3 base image for the Dockerfile, for machines that reach Debian's
# package mirror but no image registry:
#
#   bash scripts/image_base.sh [amd64|arm64]      # prints the image tag (scenepolicy-base:bookworm-ARCH)
#
# Made with debootstrap (minbase + python3, python3-venv, ca-certificates) and `docker import`, and
# cached twice: as the docker tag, and as a tarball under runs/cache/image-base/ (git-ignored), or
# $IMAGE_BASE_CACHE (.ci/run keeps it outside the clone, so a fresh clone on the same machine reuses
# it), which re-imports in seconds after the docker store was wiped. IMAGE_BASE_FRESH=1 drops both first.
# A foreign architecture (arm64 on an amd64 host) needs qemu-user-static + binfmt-support: the
# second debootstrap stage runs the target's binaries under emulation.
# The mirror is the first one in this machine's apt sources (debootstrap's default when none is found).
# The base trusts the certificate authorities this machine trusts: its CA bundle
# (/etc/ssl/certs/ca-certificates.crt, which Debian's pip reads) is copied in, so pip in the
# image build works wherever pip works on this machine (a TLS-inspecting gateway included).
set -euo pipefail
cd "$(dirname "$0")/.."
ARCH=${1:-$(dpkg --print-architecture)}
SUITE=bookworm
PACKAGES=python3,python3-venv,ca-certificates
TAG=scenepolicy-base:$SUITE-$ARCH
CACHE=${IMAGE_BASE_CACHE:-runs/cache/image-base}
TARBALL=$CACHE/$SUITE-$ARCH.tar
die() { echo "image_base.sh: $*" >&2; exit 1; }
# docker import of a root filesystem tarball as TAG for linux/ARCH. A daemon that ignores
# `import --platform` (Debian's docker.io 20.10 without experimental features) records its own
# architecture; then the image config is rewritten (docker save | fix | docker load), or a build
# with --platform linux/ARCH refuses the base ("does not match the specified platform").
import_rootfs() {
  docker import --platform "linux/$ARCH" "$1" "$TAG" >/dev/null
  [ "$(docker image inspect -f '{{.Architecture}}' "$TAG")" = "$ARCH" ] && return 0
  docker save "$TAG" | python3 -c '
import hashlib, io, json, sys, tarfile
arch, tag = sys.argv[1], sys.argv[2]
src = tarfile.open(fileobj=io.BytesIO(sys.stdin.buffer.read()))
manifest = json.load(src.extractfile("manifest.json"))
old = manifest[0]["Config"]
config = json.load(src.extractfile(old))
config["architecture"] = arch
if arch == "arm64":
    config["variant"] = "v8"
data = json.dumps(config).encode()
new = hashlib.sha256(data).hexdigest() + ".json"
manifest[0]["Config"], manifest[0]["RepoTags"] = new, [tag]
out = tarfile.open(fileobj=sys.stdout.buffer, mode="w|")
for m in src.getmembers():
    if m.name in (old, "manifest.json", "repositories"):
        continue
    out.addfile(m, src.extractfile(m) if m.isfile() else None)
for name, blob in ((new, data), ("manifest.json", json.dumps(manifest).encode())):
    info = tarfile.TarInfo(name); info.size = len(blob); out.addfile(info, io.BytesIO(blob))
out.close()
' "$ARCH" "$TAG" | docker load -q >/dev/null
  [ "$(docker image inspect -f '{{.Architecture}}' "$TAG")" = "$ARCH" ] || die "$TAG is $(docker image inspect -f '{{.Architecture}}' "$TAG"), not $ARCH, after import"
}
log() { echo "image_base.sh: $*" >&2; }

case "$ARCH" in amd64|arm64) ;; *) die "architecture '$ARCH' is not one of amd64, arm64";; esac
command -v docker >/dev/null || die "docker not found: apt-get install -y docker.io, then start dockerd"
docker info >/dev/null 2>&1 || die "the docker daemon does not answer: start it (dockerd as root) and retry"

if [ "${IMAGE_BASE_FRESH:-0}" = 1 ]; then
  docker image rm -f "$TAG" >/dev/null 2>&1 || true
  rm -f "$TARBALL"
fi
if docker image inspect "$TAG" >/dev/null 2>&1 && [ "$(docker image inspect -f '{{.Architecture}}' "$TAG")" = "$ARCH" ]; then
  log "using the cached image $TAG"
  echo "$TAG"; exit 0
fi
if [ -s "$TARBALL" ]; then
  log "importing the cached $TARBALL as $TAG"
  import_rootfs "$TARBALL"
  echo "$TAG"; exit 0
fi

[ "$(id -u)" = 0 ] || die "debootstrap needs root (run as root, or pass an existing base with BASE=...)"
command -v debootstrap >/dev/null || die "debootstrap not found: apt-get install -y debootstrap"
HOST_ARCH=$(dpkg --print-architecture)
FOREIGN=()
if [ "$ARCH" != "$HOST_ARCH" ]; then
  [ "$ARCH" = arm64 ] || die "a $ARCH base cannot be made on a $HOST_ARCH host"
  command -v qemu-aarch64-static >/dev/null || die "building an arm64 base needs emulation: apt-get install -y qemu-user-static binfmt-support"
  [ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] || die "qemu-aarch64 is not registered in /proc/sys/fs/binfmt_misc: mount binfmt_misc and run update-binfmts --enable qemu-aarch64"
  FOREIGN=(--foreign)
fi
MIRROR=$(cat /etc/apt/sources.list.d/*.sources 2>/dev/null | awk '$1 == "URIs:" && $2 !~ /security/ {print $2; exit}')
if [ -z "$MIRROR" ]; then
  MIRROR=$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null \
           | awk -v s="$SUITE" '$1 == "deb" {u = ""; for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {u = $i; break}
                                 if (u != "" && u !~ /security/ && $(i + 1) == s) {print u; exit}}')
fi
ROOT=$(mktemp -d /tmp/scenepolicy-base.XXXXXX)
trap 'rm -rf "$ROOT"' EXIT
t0=$(date +%s)
log "debootstrap $SUITE ($ARCH, minbase + $PACKAGES) from ${MIRROR:-the default mirror of debootstrap}"
debootstrap --variant=minbase --arch="$ARCH" --include="$PACKAGES" "${FOREIGN[@]}" "$SUITE" "$ROOT" ${MIRROR:+"$MIRROR"} >"$ROOT.log" 2>&1 \
  || { tail -n 20 "$ROOT.log" >&2; die "debootstrap failed (log above, full log $ROOT.log)"; }
if [ ${#FOREIGN[@]} -gt 0 ]; then
  chroot "$ROOT" /debootstrap/debootstrap --second-stage >>"$ROOT.log" 2>&1 \
    || { tail -n 20 "$ROOT.log" >&2; die "the second debootstrap stage failed under emulation (full log $ROOT.log)"; }
fi
rm -f "$ROOT.log"
chroot "$ROOT" python3 -c 'import ensurepip, ssl, venv' || die "the $ARCH root has no working python3 + venv"
if [ -s /etc/ssl/certs/ca-certificates.crt ]; then
  cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/ca-certificates.crt"
fi
rm -rf "$ROOT"/var/lib/apt/lists/* "$ROOT"/var/cache/apt/*.bin "$ROOT"/var/cache/apt/archives/*.deb "$ROOT"/usr/share/doc/* "$ROOT"/usr/share/man/*
mkdir -p "$CACHE"
tar --numeric-owner -C "$ROOT" -cf "$TARBALL.tmp" . && mv "$TARBALL.tmp" "$TARBALL"
import_rootfs "$TARBALL"
log "made $TAG in $(( $(date +%s) - t0 )) s ($(du -m "$TARBALL" | cut -f1) MB tarball in $TARBALL)"
echo "$TAG"
