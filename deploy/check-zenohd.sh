#!/usr/bin/env bash
# Checks that the stock zenoh router works with the committed configurations: installs
# zenohd 1.10.2 (the version geomag is built with; several minutes of building) under
# target/zenohd, then runs the two-site tests with it in place of `geomag router`.
# Opt-in, not part of CI.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD/target/zenohd"
if [ ! -x "$root/bin/zenohd" ]; then
    cargo install zenohd --version 1.10.2 --locked --root "$root"
fi
"$root/bin/zenohd" --version
GEOMAG_ZENOHD="$root/bin/zenohd" cargo test --workspace --test e2e sites -- --test-threads 1
