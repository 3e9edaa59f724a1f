#!/usr/bin/env bash
# Builds Eclipse's router `zenohd` and its REST plugin (`libzenoh_plugin_rest.so`) of the
# workspace's Zenoh version from their crates.io sources, with their own Cargo.lock files, into
# DIR (default target/zenohd): DIR/bin/zenohd and DIR/lib/libzenoh_plugin_rest.so. Nothing is
# built again when both are there. Both come out of the same toolchain, which zenohd requires of
# a plugin it loads.
#
#   deploy/zenoh/build-zenohd.sh [DIR]
#   DIR/bin/zenohd -c deploy/zenoh/router-rest.json5 --plugin-search-dir DIR/lib
set -euo pipefail
cd "$(dirname "$0")/../.."
version=1.10.2
dir=$(realpath -m "${1:-target/zenohd}")
if [ -x "$dir/bin/zenohd" ] && [ -f "$dir/lib/libzenoh_plugin_rest.so" ] \
  && "$dir/bin/zenohd" --version 2>/dev/null | grep -q "v$version"; then
  echo "zenohd $version and its REST plugin are in $dir"
  exit 0
fi
mkdir -p "$dir/lib" "$dir/src"
build="$dir/build"

echo "== zenohd $version (cargo install --locked)"
cargo install zenohd --version "=$version" --locked --root "$dir" --target-dir "$build" --quiet

echo "== zenoh-plugin-rest $version (its crate's own Cargo.lock)"
# The crate's source, as cargo fetches it from crates.io.
fetch="$dir/src/fetch"
mkdir -p "$fetch/src"
cat >"$fetch/Cargo.toml" <<EOF
[package]
name = "fetch-zenoh-plugin-rest"
version = "0.0.0"
edition = "2021"
publish = false
[dependencies]
zenoh-plugin-rest = "=$version"
[workspace]
EOF
: >"$fetch/src/lib.rs"
cargo fetch --quiet --manifest-path "$fetch/Cargo.toml"
registry="${CARGO_HOME:-$HOME/.cargo}/registry/src"
source=$(find "$registry" -maxdepth 2 -type d -name "zenoh-plugin-rest-$version" | head -n 1)
if [ -z "$source" ]; then
  echo "zenoh-plugin-rest $version was not fetched into $registry" >&2
  exit 1
fi
rm -rf "$dir/src/zenoh-plugin-rest"
cp -r "$source" "$dir/src/zenoh-plugin-rest"
# Its own workspace: not part of whatever directory encloses DIR.
printf '\n[workspace]\n' >>"$dir/src/zenoh-plugin-rest/Cargo.toml"
cargo build --release --locked --quiet --lib --manifest-path "$dir/src/zenoh-plugin-rest/Cargo.toml" --target-dir "$build"
cp "$build/release/libzenoh_plugin_rest.so" "$dir/lib/"
"$dir/bin/zenohd" --version
echo "zenohd and libzenoh_plugin_rest.so are in $dir"
