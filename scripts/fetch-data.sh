#!/usr/bin/env bash
# Fetches the public real scans that the real-scan bench (benches/real.rs) and
# scripts/vtk_compare.py measure, from Debian's packages, into a cache outside the tree:
#
#   head-ct.nhdr + head-ct.raw   the clinical head CT of `invesalius-examples` (Cranium.inv3:
#                                256x256x108 int16 HU, 0.957 x 0.957 x 1.5 mm), its voxels
#                                unpacked from the .inv3 (a gzip tar of a plist and the raw
#                                array) beside a detached NRRD header written from the plist
#   head-mri.nii.gz              the adult head MRI of `mricron-data` (ch2: Colin27, the whole
#                                head, 181x217x181 u8, 1 mm, MNI space), as shipped
#   head-mri-fine.nii.gz         the same head at 0.5 mm, skull stripped (ch2better:
#                                301x370x316 u8)
#   atlas/                       its atlases in MNI space (aal, brodmann, ... with their .lut
#                                and .txt)
#
# No root is needed: `apt-get download` fetches the .deb files and `dpkg-deb -x` unpacks them.
# The cache is $SAMPAR_DATA, else $XDG_CACHE_HOME/sampar-data, else ~/.cache/sampar-data.
# Run it again at any time: what is there already is kept.
set -euo pipefail

cache=${SAMPAR_DATA:-${XDG_CACHE_HOME:-$HOME/.cache}/sampar-data}
mkdir -p "$cache"
cd "$cache"
work=$(mktemp -d "$cache/.fetch.XXXXXX")
trap 'rm -rf "$work"' EXIT

need() {
  command -v "$1" >/dev/null || { echo "fetch-data.sh: needs $1 (Debian: $2)" >&2; exit 2; }
}
need apt-get apt
need dpkg-deb dpkg
need tar tar

unpack() { # package: download the .deb into $work and unpack it into $work/root
  (cd "$work" && apt-get download "$1" >/dev/null 2>"$work/apt.log") || {
    echo "fetch-data.sh: apt-get download $1 failed:" >&2
    cat "$work/apt.log" >&2
    echo "(try: sudo apt-get update, or check the network)" >&2
    exit 2
  }
  dpkg-deb -x "$work"/"$1"_*.deb "$work/root"
}

if [ ! -f head-ct.nhdr ] || [ ! -f head-ct.raw ]; then
  unpack invesalius-examples
  mkdir -p "$work/inv"
  tar xzf "$work/root/usr/share/doc/invesalius-examples/examples/Cranium.inv3" -C "$work/inv"
  plist=$(echo "$work"/inv/*/main.plist)
  # The array is numpy's C order of shape (108, 256, 256) = (z, y, x), little-endian int16.
  grep -q '<string>int16</string>' "$plist" || { echo "fetch-data.sh: Cranium.inv3 is not int16" >&2; exit 2; }
  shape=$(tr -d '\r\n\t ' <"$plist" | sed -n 's:.*<key>shape</key><array><integer>\([0-9]*\)</integer><integer>\([0-9]*\)</integer><integer>\([0-9]*\)</integer></array>.*:\3 \2 \1:p')
  spacing=$(tr -d '\r\n\t ' <"$plist" | sed -n 's:.*<key>spacing</key><array><real>\([0-9.]*\)</real><real>\([0-9.]*\)</real><real>\([0-9.]*\)</real></array>.*:\1 \2 \3:p')
  [ -n "$shape" ] && [ -n "$spacing" ] || { echo "fetch-data.sh: cannot read Cranium.inv3's plist" >&2; exit 2; }
  read -r nx ny nz <<<"$shape"
  read -r sx sy sz <<<"$spacing"
  bytes=$(stat -c %s "$work"/inv/*/matrix.dat)
  [ "$bytes" -eq $((nx * ny * nz * 2)) ] || { echo "fetch-data.sh: matrix.dat has $bytes bytes, not ${nx}x${ny}x${nz} int16" >&2; exit 2; }
  mv "$work"/inv/*/matrix.dat "$work/head-ct.raw"
  cat >"$work/head-ct.nhdr" <<EOF
NRRD0004
# The clinical head CT of Debian's invesalius-examples (Cranium.inv3, "ProMED CT 0051"), in HU.
type: int16
dimension: 3
sizes: $nx $ny $nz
spacings: $sx $sy $sz
endian: little
encoding: raw
data file: head-ct.raw
EOF
  mv "$work/head-ct.raw" "$work/head-ct.nhdr" .
  rm -rf "$work/root" "$work/inv" "$work"/*.deb
fi

if [ ! -f head-mri.nii.gz ]; then
  unpack mricron-data
  templates="$work/root/usr/share/mricron/templates"
  mkdir -p atlas
  for f in "$templates"/*; do
    case $(basename "$f") in
      ch2.nii.gz | ch2better.nii.gz) ;;
      *) cp "$f" atlas/ ;;
    esac
  done
  cp "$templates/ch2better.nii.gz" head-mri-fine.nii.gz
  cp "$templates/ch2.nii.gz" "$work/head-mri.nii.gz"
  mv "$work/head-mri.nii.gz" .
fi

echo "real scans in $cache:"
ls -l "$cache" | sed 1d
