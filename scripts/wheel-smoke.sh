#!/usr/bin/env bash
# Wheel smoke test: build the wheel from the checkout's files, install it (not editable, core
# dependencies only) into a fresh venv in a temp folder, and run `cdmp` from outside the
# checkout. Fails if the build, the install or any command fails. Uses pip's cache and the
# configured package index, as scripts/bootstrap.sh does.
set -euo pipefail
cd "$(dirname "$0")/.."
repo="$PWD"
py="${PYTHON:-python3}"
tmp="$(mktemp -d "${TMPDIR:-/tmp}/cdmp-wheel.XXXXXX")"
driver=""
trap '[ -z "$driver" ] || kill "$driver" 2>/dev/null || true; rm -rf "$tmp"' EXIT
t0=$SECONDS

# the files git knows (tracked, or new and not ignored): what a fresh clone builds from; the
# copy keeps setuptools' build/ and *.egg-info out of the checkout
mkdir "$tmp/src"
if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    git ls-files -z --cached --others --exclude-standard \
        | while IFS= read -r -d '' f; do if [ -e "$f" ]; then printf '%s\0' "$f"; fi; done \
        | tar --null -T - -cf - | tar -xf - -C "$tmp/src"
else
    tar --exclude=./.venv --exclude=./build --exclude='*.egg-info' -cf - . \
        | tar -xf - -C "$tmp/src"
fi
pip() {  # quiet, its log shown only if it fails
    if ! "$tmp/venv/bin/python" -m pip "$@" >"$tmp/pip.log" 2>&1; then
        cat "$tmp/pip.log" >&2
        echo "wheel-smoke: FAILED: pip $*" >&2
        exit 1
    fi
}
"$py" -m venv "$tmp/venv"
pip wheel --no-deps -w "$tmp/dist" "$tmp/src"
wheel=("$tmp"/dist/compliant_dmp-*.whl)
echo "wheel-smoke: built $(basename "${wheel[0]}") in $((SECONDS - t0)) s"
pip install --no-compile "${wheel[0]}"  # no .pyc for the dependencies: most of the time
echo "wheel-smoke: installed it with its dependencies at $((SECONDS - t0)) s"

# from outside the checkout, with nothing of it on the path
cd "$tmp"
unset PYTHONPATH
cdmp="$tmp/venv/bin/cdmp"
where="$("$tmp/venv/bin/python" -c 'import cdmp, os; print(os.path.dirname(cdmp.__file__))')"
case "$where" in
    "$tmp/venv/"*) ;;
    *) echo "wheel-smoke: cdmp imported from $where, not from the venv" >&2; exit 1 ;;
esac
port="$("$tmp/venv/bin/python" -c 'from cdmp.bus import free_base_port; print(free_base_port())')"
export CDMP_BUS_PORT="$port"
run() {
    echo "wheel-smoke: cdmp $*"
    if ! "$cdmp" "$@" >"$tmp/out.txt" 2>&1; then
        cat "$tmp/out.txt" >&2
        echo "wheel-smoke: FAILED: cdmp $* (installed from the wheel, run in $tmp)" >&2
        exit 1
    fi
}
run --help
run telemetry --help
run certs --help
run library list --root "$tmp/library"
run bench bus -n 50
tail -n 3 "$tmp/out.txt"
# a simulated driver (the packaged MJCF and Zenoh profile) recorded to MCAP by telemetry
"$cdmp" driver sim >"$tmp/driver.log" 2>&1 &
driver=$!
for _ in $(seq 30); do
    if "$cdmp" telemetry --once --duration 1 --record "$tmp/run.mcap" --force \
        >"$tmp/out.txt" 2>&1; then
        break
    fi
    if ! kill -0 "$driver" 2>/dev/null; then
        cat "$tmp/driver.log" >&2
        echo "wheel-smoke: FAILED: cdmp driver sim exited" >&2
        exit 1
    fi
done
run telemetry --once --duration 1 --record "$tmp/run.mcap" --force
grep -q "DriverState" "$tmp/out.txt" || { cat "$tmp/out.txt" >&2; exit 1; }
kill "$driver"
wait "$driver" || true
driver=""
# without the tools extra, plotting says what to install (with it, it plots)
if "$tmp/venv/bin/python" -c 'import matplotlib' 2>/dev/null; then
    run plot "$tmp/run.mcap" --out "$tmp/plots"
else
    echo "wheel-smoke: cdmp plot (no matplotlib: must name the extra)"
    if "$cdmp" plot "$tmp/run.mcap" --out "$tmp/plots" >"$tmp/out.txt" 2>&1 \
        || ! grep -q "compliant-dmp\[tools\]" "$tmp/out.txt"; then
        cat "$tmp/out.txt" >&2
        echo "wheel-smoke: FAILED: cdmp plot without matplotlib did not name the extra" >&2
        exit 1
    fi
fi
echo "wheel-smoke: passed in $((SECONDS - t0)) s (repo $repo)"
