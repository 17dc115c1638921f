#!/usr/bin/env bash
# Are two rendered splits the same? Prints, for each folder, the number of images, the md5 of all
# metadata (json/txt files, in path order) and the md5 of every EVERY-th image (default 60).
# Usage: bash experiments/compare_homes.sh DIR_A DIR_B [EVERY]
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: ${0##*/} DIR_A DIR_B [EVERY]" >&2; exit 2; }
every=${3:-60}
sample=$(cd "$1" && find . -name "*.jpg" | sort | awk -v k="$every" 'NR % k == 0')
for d in "$1" "$2"; do
  [ -d "$d" ] || { echo "${0##*/}: $d is not a folder" >&2; exit 2; }
  ( cd "$d"
    meta=$(find . \( -name "*.json" -o -name "*.txt" \) | sort | xargs cat | md5sum | cut -c1-32)
    imgs=$(printf '%s\n' "$sample" | xargs md5sum | md5sum | cut -c1-32)
    echo "$d: $(find . -name '*.jpg' | wc -l) images, metadata md5 $meta, $(printf '%s\n' "$sample" | wc -l) sampled images md5 $imgs" )
done
