#!/usr/bin/env bash
# Starts a master and two slaves of the `trio` fleet on this machine with simulated drives and
# injected clock errors, drives the short path with mprd-host, prints the status and saves the
# drive data. Usage: deploy/run-trio.sh [OUT.json]
set -euo pipefail
cd "$(dirname "$0")/examples"
cargo build -q -p mprd-master -p mprd-slave -p mprd-host
bin=../../target/debug
ep=tcp/127.0.0.1:7447
"$bin/mprd-master" --fleet trio.toml --listen "$ep" & m=$!
"$bin/mprd-slave" --model robot2.toml --robot front --fleet trio --connect "$ep" --clock-offset-ms 500 --clock-drift-ppm 100 & f=$!
"$bin/mprd-slave" --model robot2.toml --robot rear --fleet trio --connect "$ep" --clock-offset-ms -500 --clock-drift-ppm -100 & r=$!
trap 'kill $m $f $r 2>/dev/null' EXIT
sleep 2
h() { "$bin/mprd-host" "$@" --fleet trio --connect "$ep"; }
h settings drive-short.toml
h init
h reference
h align
sleep 0.5
h start
sleep 4
h status
h data --out "${1:-/tmp/trio-data.json}"
