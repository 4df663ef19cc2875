#!/usr/bin/env bash
# Installs everything ooc needs to build, test and benchmark, from Debian 12 packages only.
# Run as root on a fresh machine; safe to run again.
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive
packages=(
  build-essential cmake              # compiler (g++ with OpenMP), build
  libembree-dev                       # reference closest hits and builders (tests, benchmarks)
  libtinyobjloader-dev                # OBJ ingest
  libglm-dev                          # vector maths
  doctest-dev                         # tests
  libbenchmark-dev                    # benchmarks
  libstb-dev                          # PNG output
  libcli11-dev                        # ooc_trace command line
  nlohmann-json3-dev                  # statistics JSON
  gnuplot-nox                         # the trade-off study's plots (bench/study_tradeoffs)
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  apt-get update -qq
  apt-get install -y -qq "${missing[@]}"
fi
