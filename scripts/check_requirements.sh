#!/usr/bin/env bash
# Resolve the image's pinned requirements (deploy/requirements-*.txt) for every target the
# Dockerfile builds, without installing anything: CPython 3.11 on x86_64 and aarch64 (Debian
# bookworm, the CPU images) and 3.10 on aarch64 (JetPack 6, onnxruntime from the base image, numpy of
# requirements-ort-preinstalled.txt), and the stand-in base of that path `make image-test` builds
# (requirements-ort-base.txt, 3.11 x86_64).
# Fails when a pin has no wheel for a target, or when the pins miss a dependency.
#   bash scripts/check_requirements.sh [PIP]       (default .venv/bin/pip)
set -euo pipefail
cd "$(dirname "$0")/.."
PIP=${1:-.venv/bin/pip}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
platforms() { for g in manylinux_2_28 manylinux_2_17 manylinux2014; do echo "--platform ${g}_$1"; done; }
status=0
for target in "3.11 x86_64 serve,onnxruntime" "3.11 aarch64 serve,onnxruntime" "3.10 aarch64 serve,ort-preinstalled" \
              "3.11 x86_64 ort-base"; do
  read -r py arch names <<<"$target"
  files=()
  for name in ${names//,/ }; do
    # pip evaluates requirement markers with its own interpreter, not --python-version: select the lines here
    sed -E "s/; python_version (>=|<) \"3.11\"$/ \1/" "deploy/requirements-$name.txt" \
      | awk -v arch="$arch" '{ if (match($0, /; platform_machine == "[a-z0-9_]+"$/)) { m = substr($0, RSTART); gsub(/.*== "|"$/, "", m); line = $0; sub(/ *;.*/, "", line); if (m == arch) print line } else print }' \
      | awk -v py="$py" '{ if ($NF == ">=") { if (py >= "3.11") print $1 } else if ($NF == "<") { if (py < "3.11") print $1 } else print }' \
      > "$tmp/$name-$py.txt"
    files+=(-r "$tmp/$name-$py.txt")
  done
  # shellcheck disable=SC2046
  if ! "$PIP" install -q --dry-run --ignore-installed --target "$tmp/t" --python-version "$py" $(platforms "$arch") \
        --only-binary=:all: --report "$tmp/report.json" "${files[@]}" >"$tmp/log" 2>&1; then
    echo "check_requirements.sh: CPython $py $arch: pip cannot resolve the pins:" >&2
    grep -v "is ignored" "$tmp/log" | tail -n 5 >&2
    status=1; continue
  fi
  python3 - "$tmp/report.json" "${files[@]}" "$py $arch" <<'PY' || status=1
import json, re, sys
report, target = sys.argv[1], sys.argv[-1]
files = [f for f in sys.argv[2:-1] if f != "-r"]
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
pinned = {norm(l.split("==")[0]) for f in files for l in open(f) if "==" in l and not l.startswith("#")}
got = {norm(i["metadata"]["name"]): i["metadata"]["version"] for i in json.load(open(report))["install"]}
extra = sorted(set(got) - pinned)
if extra:
    sys.exit(f"check_requirements.sh: CPython {target}: the pins miss dependencies {extra}: add them to deploy/requirements-serve.txt")
print(f"CPython {target}: {len(got)} pinned packages resolve")
PY
done
exit $status
