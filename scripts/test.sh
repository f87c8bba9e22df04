#!/usr/bin/env bash
# The README's test command: every Rust test, every bench and binary built, then the Python
# package in a virtual environment of its own and its tests. `.ci/run` runs exactly this.
#
# What it needs and does not find, it installs where it can:
#   - Debian's chromium and chromium-driver, for the viewer's browser test (apt-get, as root or
#     through sudo). Where they cannot be installed, the browser test says "skipped: ..." and
#     passes, and the list at the end names it.
#   - Debian's openmpi-bin, libopenmpi-dev and libclang-dev, for the MPI tests (the binary built
#     with the `mpi` feature under mpirun). Where they cannot be installed, those tests say
#     "skipped: ..." and the list at the end names them.
#   - a Python virtual environment in target/venv (ignored by git, beside the build), with
#     maturin, numpy and pytest from PyPI; never the system interpreter's site-packages.
#
# Environment:
#   SAMPAR_NO_BROWSER=1   behave as on a machine without chromium: install nothing, hide
#                         /usr/bin/chromium and /usr/bin/chromedriver from the tests
#   SAMPAR_NO_MPI=1       behave as on a machine without Open MPI: install nothing, skip the
#                         MPI tests
#   SAMPAR_VENV=DIR       the virtual environment to make or reuse (default target/venv)
#   PROPTEST_CASES=N      more (or fewer) cases for every property test
set -euo pipefail
cd "$(dirname "$0")/.."

log_dir=target/test-logs
mkdir -p "$log_dir"
skipped="$log_dir/skipped.txt"
: >"$skipped"

# Runs a command as root: directly when we are root, else through sudo when it works without
# a password. Fails (returns 1) when neither is possible.
as_root() {
  if [ "$(id -u)" = 0 ]; then
    "$@"
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    sudo -n "$@"
  else
    return 1
  fi
}

apt_updated=
apt_install() {
  command -v apt-get >/dev/null || return 1
  if [ -z "$apt_updated" ]; then
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq || return 1
    apt_updated=1
  fi
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

# --- The browser ------------------------------------------------------------------------------
if [ "${SAMPAR_NO_BROWSER:-}" = 1 ]; then
  echo "SAMPAR_NO_BROWSER=1: the browser test runs as on a machine without chromium"
  export CHROMIUM=/nonexistent/chromium CHROMEDRIVER=/nonexistent/chromedriver
elif [ -z "${CHROMIUM:-}" ] && { [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; }; then
  echo "installing Debian's chromium and chromium-driver for the viewer's browser test ..."
  if ! apt_install chromium chromium-driver; then
    echo "could not install chromium (not root, no sudo, or no apt-get): the browser test will be skipped"
  fi
fi

# --- Rust ---------------------------------------------------------------------------------------
cargo --version
# --show-output puts what passing tests printed in the log, "skipped: ..." lines among it; the
# terminal gets the log without those blocks, and the list at the end names the skips.
set +e
cargo test --workspace --profile ci -- --show-output 2>&1 | tee "$log_dir/cargo-test.log" \
  | awk '/^successes:$/ { hide = 1 } /^test result:/ { hide = 0 } !hide'
status=${PIPESTATUS[0]}
set -e
if [ "$status" != 0 ]; then
  echo "cargo test failed (exit $status); the whole log is $log_dir/cargo-test.log" >&2
  exit "$status"
fi
awk '/^---- .* stdout ----$/ { test = $2 } /^skipped: / { print test ": " substr($0, 10) }' \
  "$log_dir/cargo-test.log" >>"$skipped"
cargo build --workspace --bins --benches --profile ci

# --- MPI ----------------------------------------------------------------------------------------
# The sort-last tests (tests/distributed.rs) need the binary built with the `mpi` feature, which
# needs Open MPI and libclang; without them they say "skipped: MPI ..." above.
mpi_ready() {
  command -v mpirun >/dev/null && dpkg -s libopenmpi-dev libclang-dev >/dev/null 2>&1
}
if [ "${SAMPAR_NO_MPI:-}" = 1 ]; then
  echo "SAMPAR_NO_MPI=1: the MPI tests are skipped as on a machine without Open MPI"
elif ! mpi_ready; then
  echo "installing Debian's openmpi-bin, libopenmpi-dev and libclang-dev for the MPI tests ..."
  apt_install openmpi-bin libopenmpi-dev libclang-dev \
    || echo "could not install Open MPI (not root, no sudo, or no apt-get): the MPI tests will be skipped"
fi
if [ "${SAMPAR_NO_MPI:-}" != 1 ] && mpi_ready; then
  set +e
  cargo test --profile ci --features mpi --test tests distributed -- --show-output 2>&1 \
    | tee "$log_dir/cargo-test-mpi.log" | awk '/^successes:$/ { hide = 1 } /^test result:/ { hide = 0 } !hide'
  status=${PIPESTATUS[0]}
  set -e
  if [ "$status" != 0 ]; then
    echo "the MPI tests failed (exit $status); the whole log is $log_dir/cargo-test-mpi.log" >&2
    exit "$status"
  fi
  # They ran: the first run's "built without --features mpi" skips are not skips.
  grep -v 'built without --features mpi' "$skipped" >"$skipped.tmp" || true
  mv "$skipped.tmp" "$skipped"
  awk '/^---- .* stdout ----$/ { test = $2 } /^skipped: / { print test ": " substr($0, 10) }' \
    "$log_dir/cargo-test-mpi.log" >>"$skipped"
fi

# --- Python -------------------------------------------------------------------------------------
venv=${SAMPAR_VENV:-target/venv}
python=${PYTHON:-python3}
"$python" --version
if [ ! -x "$venv/bin/python" ]; then
  if ! "$python" -m venv "$venv" 2>/dev/null; then
    rm -rf "$venv"
    # Debian splits venv's ensurepip into python3-venv.
    echo "installing Debian's python3-venv ..."
    apt_install python3-venv || {
      echo "cannot make a virtual environment: install python3-venv (apt-get install python3-venv)" >&2
      exit 1
    }
    "$python" -m venv "$venv"
  fi
fi
"$venv/bin/python" -m pip install -q --upgrade pip
MATURIN_PEP517_ARGS="--profile ci" "$venv/bin/python" -m pip install -q ./crates/python pytest
set +e
"$venv/bin/python" -m pytest -rs crates/python/tests 2>&1 | tee "$log_dir/pytest.log"
status=${PIPESTATUS[0]}
set -e
if [ "$status" != 0 ]; then
  exit "$status"
fi
grep -E '^SKIPPED' "$log_dir/pytest.log" | sed 's/^/python: /' >>"$skipped" || true

# --- What did not run ---------------------------------------------------------------------------
echo
if [ -s "$skipped" ]; then
  echo "Skipped tests (they passed without running what this machine lacks):"
  sort -u "$skipped" | sed 's/^/  /'
else
  echo "Skipped tests: none"
fi
