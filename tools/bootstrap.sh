#!/usr/bin/env bash
# Set up dualstage from a fresh clone: .venv with the pins of requirements.lock, the ROS 2
# Jazzy wheels' CMake paths repaired, and ros2_ws built with colcon. Idempotent: what has not
# changed (lock file, interpreter, mode, package sources) is not redone.
#
# Modes:
#   wheels  (default)  ROS 2 Jazzy from PyPI wheels; the venv is the ROS install prefix.
#   system             a full ROS 2 Jazzy install is sourced (ROS_DISTRO=jazzy and a prefix on
#                      AMENT_PREFIX_PATH providing rclpy): venv with --system-site-packages,
#                      only the pins not tagged "# ros-wheels" that the system lacks.
#
# Usage: tools/bootstrap.sh [--force]    (--force: reinstall the pins and rebuild everything)
# Env:   PYTHON=/path/to/python3.1x to choose the interpreter for a new .venv.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
WS="$ROOT/ros2_ws"
LOCK="$ROOT/requirements.lock"
STAMPS="$VENV/.dualstage"
BUILD_STAMPS="$WS/install/.dualstage-stamps"
FORCE=0
[[ "${1:-}" == "--force" ]] && FORCE=1

die() { echo "bootstrap: error: $*" >&2; npm_join 2>/dev/null || true; exit 1; }
say() { echo "bootstrap: $*"; }
sha() { sha256sum | cut -c1-64; }

# run_with_progress LOG STATUS_FN CMD...: run CMD with its output in LOG; every
# PROGRESS_PERIOD_S seconds print "bootstrap:   <STATUS_FN LOG> (<elapsed> s)" so that a long
# step is never silent. Returns CMD's exit status.
PROGRESS_PERIOD_S="${PROGRESS_PERIOD_S:-5}"
run_with_progress() {
    local log="$1" status_fn="$2" pid rc start waited errexit=0
    shift 2
    [[ $- == *e* ]] && errexit=1
    start=$SECONDS
    "$@" > "$log" 2>&1 &
    pid=$!
    while kill -0 "$pid" 2>/dev/null; do
        waited=0
        while (( waited < PROGRESS_PERIOD_S * 10 )) && kill -0 "$pid" 2>/dev/null; do
            sleep 0.1
            waited=$((waited + 1))
        done
        kill -0 "$pid" 2>/dev/null || break
        say "  $("$status_fn" "$log") ($((SECONDS - start)) s)"
    done
    set +e
    wait "$pid"
    rc=$?
    (( errexit )) && set -e
    return $rc
}
pip_status() {
    local collected
    collected="$(grep -cE '^(Collecting|Requirement already satisfied) ' "$1" 2>/dev/null || true)"
    if grep -q '^Installing collected packages' "$1" 2>/dev/null; then
        echo "pip: installing ${collected:-0} downloaded packages"
    else
        echo "pip: ${collected:-0} of $PIN_COUNT pins fetched$(grep -o 'Downloading [^ ]*' "$1" \
            2>/dev/null | tail -n1 | sed 's/^Downloading /, now /')"
    fi
}
colcon_status() {
    local last built
    last="$(grep -E '^(Starting|Finished) +[<>]{3}' "$1" 2>/dev/null | tail -n1 || true)"
    built="$(grep -c '^Finished' "$1" 2>/dev/null || true)"
    echo "colcon: ${last:-starting} (${built:-0} of ${#CHANGED[@]} built)"
}
uv_status() {
    local last
    last="$(grep -E '^(Resolved|Prepared|Installed|Uninstalled|Downloading|Building|Built) ' \
        "$1" 2>/dev/null | tail -n1 || true)"
    echo "uv: ${last:-starting}"
}
npm_status() { echo "npm ci: installing $(basename "$(dirname "$1")")"; }

cd "$ROOT"
[[ -f "$LOCK" ]] || die "requirements.lock not found in $ROOT"

# --- mode ---------------------------------------------------------------------------------
ROS_PREFIX=""
if [[ "${ROS_DISTRO:-}" == "jazzy" && -n "${AMENT_PREFIX_PATH:-}" ]]; then
    IFS=: read -ra _prefixes <<< "$AMENT_PREFIX_PATH"
    for _p in "${_prefixes[@]}"; do
        case "$_p" in "$ROOT"|"$ROOT"/*|"") continue ;; esac
        if [[ -e "$_p/share/ament_index/resource_index/packages/rclpy" ]]; then
            ROS_PREFIX="$_p"
            break
        fi
    done
fi
if [[ -n "$ROS_PREFIX" ]]; then MODE="system:$ROS_PREFIX"; else MODE="wheels"; fi

# --- interpreter --------------------------------------------------------------------------
py_version() { "$1" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null; }
supported() { [[ "$1" == "3.11" || "$1" == "3.12" ]]; }

# an existing .venv is kept while it runs a supported Python and was made for this mode
if [[ -e "$VENV" ]]; then
    _had="$(cat "$STAMPS/venv" 2>/dev/null || echo unknown)"
    _ver="$(py_version "$VENV/bin/python" || true)"
    if ! supported "$_ver" || [[ "${_had% python*}" != "$MODE" ]]; then
        say "environment changed ($_had -> $MODE): recreating .venv and ros2_ws"
        rm -rf "$VENV" "$WS/build" "$WS/install" "$WS/log"
    fi
fi

PY=""
if [[ -x "$VENV/bin/python" ]]; then
    PYVER="$(py_version "$VENV/bin/python")"
elif [[ -n "${PYTHON:-}" ]]; then
    PYVER="$(py_version "$PYTHON" || true)"
    supported "$PYVER" || die "Python 3.11 or 3.12 required; PYTHON=$PYTHON is ${PYVER:-not runnable}"
    PY="$PYTHON"
elif [[ -n "$ROS_PREFIX" ]]; then
    # the interpreter the sourced ROS install was built for
    for _d in "$ROS_PREFIX"/lib/python3.*/site-packages; do
        [[ -d "$_d" ]] || continue
        _v="$(basename "$(dirname "$_d")")"
        for _c in "/usr/bin/$_v" "$_v"; do
            if command -v "$_c" >/dev/null 2>&1; then PY="$(command -v "$_c")"; break 2; fi
        done
    done
    [[ -n "$PY" ]] || die "no python3.x matching $ROS_PREFIX/lib/python3.*/site-packages found"
    PYVER="$(py_version "$PY" || true)"
    supported "$PYVER" || die "Python 3.11 or 3.12 required; $ROS_PREFIX uses Python ${PYVER:-?}"
else
    for _c in python3 python3.12 python3.11; do
        command -v "$_c" >/dev/null 2>&1 || continue
        PYVER="$(py_version "$_c" || true)"
        if supported "$PYVER"; then PY="$(command -v "$_c")"; break; fi
    done
    [[ -n "$PY" ]] || die "Python 3.11 or 3.12 required; python3 is" \
        "$(py_version python3 || echo 'missing') (set PYTHON=/path/to/python3.12)"
fi

# --- node packages of the Foxglove check (tools/foxglove_check) ---------------------------
# The libraries Foxglove decodes recordings with, pinned by package-lock.json; the tests use
# them to check that every recording opens in Foxglove. Skipped (with a note) without npm,
# a warning if npm ci fails (the rest of the project does not need it). Runs in the
# background while the pins install (it needs neither the venv nor ros2_ws); joined by
# npm_join before the workspace is built, and by die().
NPM_PID=""
npm_step() {
    local fox="$ROOT/tools/foxglove_check" key
    [[ -f "$fox/package-lock.json" ]] || return 0
    key="$( (cat "$fox/package-lock.json"; node --version 2>/dev/null || true) | sha)"
    if [[ $FORCE == 0 && -d "$fox/node_modules" \
          && "$(cat "$fox/node_modules/.dualstage-npm" 2>/dev/null)" == "$key" ]]; then
        say "node packages up to date (tools/foxglove_check)"
    elif ! command -v npm >/dev/null 2>&1 || ! command -v node >/dev/null 2>&1; then
        say "note: node/npm not found: tools/foxglove_check not installed (the Foxglove" \
            "decoding tests will be skipped, or fail under make test)"
    else
        say "npm ci in tools/foxglove_check ($(grep -c '"node_modules/' \
            "$fox/package-lock.json") packages, beside the pins; log tools/foxglove_check/npm.log)"
        if (cd "$fox" && run_with_progress "$fox/npm.log" npm_status \
                npm ci --no-audit --no-fund); then
            echo "$key" > "$fox/node_modules/.dualstage-npm"
            say "npm ci done (tools/foxglove_check)"
        else
            # not fatal: make run and simulate do not need it; make test fails those tests
            say "warning: npm ci failed in tools/foxglove_check:" \
                "$(grep -m1 -i 'err' "$fox/npm.log" | cut -c1-160); see $fox/npm.log"
        fi
    fi
    return 0
}
npm_join() {
    if [[ -n "${NPM_PID:-}" ]]; then
        wait "$NPM_PID" || true
        NPM_PID=""
    fi
}
npm_step &
NPM_PID=$!

# --- venv ---------------------------------------------------------------------------------
WANT_VENV="$MODE python$PYVER"
if [[ ! -x "$VENV/bin/python" ]]; then
    say "creating .venv with $PY (Python $PYVER, mode $MODE)"
    venv_args=()
    [[ -n "$ROS_PREFIX" ]] && venv_args+=(--system-site-packages)
    "$PY" -m venv "${venv_args[@]}" "$VENV" || die "could not create .venv with $PY"
    mkdir -p "$STAMPS"
    echo "$WANT_VENV" > "$STAMPS/venv"
fi
VPY="$VENV/bin/python"

# install_with_pip: the pins of $REQ with pip (the fallback of uv); dies with the reason
install_with_pip() {
    say "installing pinned packages from requirements.lock ($PIN_COUNT pins; log .venv/.dualstage/pip.log)"
    pip_args=(--disable-pip-version-check --no-deps --progress-bar off)
    [[ $FORCE == 1 ]] && pip_args+=(--force-reinstall)
    if ! run_with_progress "$STAMPS/pip.log" pip_status \
            "$VPY" -m pip install "${pip_args[@]}" -r "$REQ"; then
        log="$STAMPS/pip.log"
        if grep -qiE "Could not fetch|NewConnectionError|Max retries exceeded|Name or service not known|Temporary failure in name resolution|Network is unreachable|ConnectTimeout|ReadTimeout|ProxyError|SSLError" "$log"; then
            why="$(grep -m1 -oE "Failed to establish a new connection: [^')]*|Temporary failure in name resolution|Name or service not known|Network is unreachable|Read timed out|Connect(ion)? ?[Tt]imeout[^')]*|SSLError[^')]*|ProxyError[^')]*" "$log" || true)"
            die "package registry unreachable (${why:-see log}); pip could not download the pins; see $log"
        fi
        if grep -q "No matching distribution found for" "$log"; then
            die "pip: $(grep -m1 -o 'No matching distribution found for.*' "$log") (registry has no such pin?); see $log"
        fi
        die "pip install failed: $(grep -m1 '^ERROR' "$log" | cut -c1-200); see $log"
    fi
}

# --- pinned packages ----------------------------------------------------------------------
DEPS_KEY="$( (cat "$LOCK"; echo "$WANT_VENV") | sha)"
if [[ $FORCE == 1 || "$(cat "$STAMPS/deps" 2>/dev/null)" != "$DEPS_KEY" ]]; then
    mkdir -p "$STAMPS"
    REQ="$LOCK"
    if [[ -n "$ROS_PREFIX" ]]; then
        # Full ROS install: skip the ROS wheels and keep what the system already has (e.g.
        # numpy, whose ABI the system's generated message modules were built against).
        REQ="$STAMPS/requirements.system.txt"
        "$VPY" - "$LOCK" > "$REQ" <<'EOF'
import importlib.metadata as md, re, sys
for line in open(sys.argv[1]):
    line = line.strip()
    if not line or line.startswith('#') or line.endswith('# ros-wheels'):
        continue
    name = re.split(r'[=;<> ]', line, maxsplit=1)[0]
    try:
        md.version(name)
    except md.PackageNotFoundError:
        print(line)
EOF
    fi
    PIN_COUNT="$(grep -c '==' "$REQ" || true)"
    # uv (its own pin in requirements.lock) installs the same pins about ten times faster
    # than pip; pip is the fallback when uv cannot be had or fails, and with
    # DUALSTAGE_INSTALLER=pip. --link-mode copy: repair_cmake_paths.py rewrites files of
    # the venv in place, which must not reach uv's cache through hard links.
    UV_PIN="$(grep -m1 -oE '^uv==[^ ;]+' "$REQ" || true)"
    installed=""
    if [[ -n "$UV_PIN" && "${DUALSTAGE_INSTALLER:-uv}" != "pip" ]]; then
        say "installing pinned packages from requirements.lock with $UV_PIN ($PIN_COUNT pins;" \
            "log .venv/.dualstage/uv.log)"
        uv_args=(pip install --python "$VPY" --no-deps --link-mode copy)
        [[ $FORCE == 1 ]] && uv_args+=(--reinstall)
        if [[ "$("$VENV/bin/uv" --version 2>/dev/null | cut -d' ' -f2)" != "${UV_PIN#uv==}" ]] \
                && ! "$VPY" -m pip install --disable-pip-version-check --no-deps \
                    --progress-bar off "$UV_PIN" > "$STAMPS/uv.log" 2>&1; then
            say "  $UV_PIN could not be installed ($(grep -m1 '^ERROR' "$STAMPS/uv.log" \
                | cut -c1-120)): installing with pip instead"
        elif run_with_progress "$STAMPS/uv.log" uv_status \
                "$VENV/bin/uv" "${uv_args[@]}" -r "$REQ"; then
            installed=uv
        else
            say "  uv failed ($(grep -m1 -E '^(error|  Caused by)' "$STAMPS/uv.log" \
                | cut -c1-120)): installing with pip instead"
        fi
    fi
    [[ -n "$installed" ]] || install_with_pip
    if [[ -z "$ROS_PREFIX" ]]; then
        "$VPY" -m pip check > "$STAMPS/pip-check.log" 2>&1 \
            || die "inconsistent pins in requirements.lock: $(head -n1 "$STAMPS/pip-check.log"); run make lock"
        "$VPY" "$ROOT/tools/repair_cmake_paths.py" "$VENV" || die "repairing CMake paths failed"
    fi
    echo "$DEPS_KEY" > "$STAMPS/deps"
else
    say "pinned packages up to date"
fi

npm_join

# --- workspace ----------------------------------------------------------------------------
mkdir -p "$WS/src"
PACKAGES=()
for _xml in "$ROOT"/*/package.xml; do
    _pkg="$(basename "$(dirname "$_xml")")"
    PACKAGES+=("$_pkg")
    [[ "$(readlink "$WS/src/$_pkg" 2>/dev/null)" == "../../$_pkg" ]] || ln -sfn "../../$_pkg" "$WS/src/$_pkg"
done

# colcon's install layout; a change of flavour needs a clean build and install space
FLAVOR="symlink-install"
if [[ -d "$WS/install" && "$(cat "$BUILD_STAMPS/flavor" 2>/dev/null)" != "$FLAVOR" ]]; then
    say "ros2_ws install layout changed: cleaning ros2_ws/build and ros2_ws/install"
    rm -rf "$WS/build" "$WS/install"
fi

# What a package's build depends on. ament_cmake (dualstage_msgs): every file. ament_python
# with --symlink-install: the install links to the source tree, so edits and new modules are
# live without a rebuild; only the metadata (entry points, data files) needs one.
pkg_key() {
    local files
    if grep -q '<build_type>ament_python</build_type>' "$ROOT/$1/package.xml"; then
        files=(-path "$1/setup.py" -o -path "$1/setup.cfg" -o -path "$1/package.xml" \
               -o -path "$1/resource/*")
    else
        files=(-true)
    fi
    (cd "$ROOT" && find "$1" -type f \( "${files[@]}" \) ! -path '*/__pycache__/*' \
        ! -name '*.pyc' ! -path '*.egg-info/*' -print0 \
        | LC_ALL=C sort -z | xargs -0 sha256sum; echo "$DEPS_KEY $FLAVOR") | sha
}
CHANGED=()
declare -A KEYS
for _pkg in "${PACKAGES[@]}"; do
    KEYS[$_pkg]="$(pkg_key "$_pkg")"
    if [[ $FORCE == 1 || ! -f "$WS/install/$_pkg/share/$_pkg/package.xml" \
          || "$(cat "$BUILD_STAMPS/$_pkg" 2>/dev/null)" != "${KEYS[$_pkg]}" ]]; then
        CHANGED+=("$_pkg")
    fi
done

if [[ ${#CHANGED[@]} -eq 0 ]]; then
    say "ros2_ws up to date (${#PACKAGES[@]} packages)"
    exit 0
fi

say "colcon build: ${CHANGED[*]}"
(
    export VIRTUAL_ENV="$VENV"
    export PATH="$VENV/bin:$PATH"
    # drop this repo's own entries (a sourced env.sh: stale overlay), keep the rest
    filter() { tr ':' '\n' <<< "${1:-}" | grep -v -e "^$ROOT/" -e "^$ROOT\$" -e '^$' | paste -sd: -; }
    for _var in AMENT_PREFIX_PATH CMAKE_PREFIX_PATH PYTHONPATH LD_LIBRARY_PATH; do
        _val="$(filter "${!_var:-}")"
        if [[ -n "$_val" ]]; then export "$_var=$_val"; else unset "$_var"; fi
    done
    unset COLCON_PREFIX_PATH
    # colcon's default make flags are -jN -lN: the load limit makes the message package's ~70
    # compiles run one at a time whenever other work loads the machine (2.5 min instead of
    # under one). -jN alone; this also drops the flags of an outer `make` (its variables).
    export MAKEFLAGS="-j$(nproc)"
    if [[ -z "$ROS_PREFIX" ]]; then
        # ROS 2 from wheels: the venv is the only underlay
        export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
        export AMENT_PREFIX_PATH="$VENV"
        export CMAKE_PREFIX_PATH="$VENV"
    fi
    cd "$WS"
    mkdir -p log
    set +e
    # `python -m colcon` so that setup.py runs on the venv's interpreter and the installed
    # executables get its shebang (a system colcon would give them /usr/bin/python3)
    # Workers: at least 4. The message package builds alone (everything depends on it) and
    # its compiles are MAKEFLAGS' -jN; after it, the ament_python packages are a chain
    # common -> {bag, fine, governor, mpc} -> sim -> bringup of mostly waiting (setup.py
    # start-up, colcon's environment scripts), whose 4-wide level would take two rounds
    # with one worker per core (issue 17.4)
    workers=$(( $(nproc) > 4 ? $(nproc) : 4 ))
    run_with_progress log/bootstrap-colcon.log colcon_status \
        "$VENV/bin/python" -m colcon build --symlink-install --packages-select "${CHANGED[@]}" \
        --executor parallel --parallel-workers "$workers" \
        --event-handlers console_cohesion- console_start_end+ summary+ \
        --cmake-args -DBUILD_TESTING=OFF "-DPython3_EXECUTABLE=$VENV/bin/python"
    rc=$?
    grep -E '^(Starting|Finished|Failed|Aborted) +[<>]{3}|^Summary:|^  [0-9]+ packages? (failed|aborted)' \
        log/bootstrap-colcon.log | sed 's/^/  /'
    exit $rc
) || {
    rc=$?
    for _pkg in "${CHANGED[@]}"; do rm -f "$BUILD_STAMPS/$_pkg"; done  # partial installs
    log="$WS/log/bootstrap-colcon.log"
    if grep -q 'No module named colcon' "$log" 2>/dev/null; then
        die "colcon not found by $VENV/bin/python; is colcon-common-extensions installed?"
    fi
    failed="$( (grep -o 'Failed *<<< [A-Za-z0-9_]*' "$log" || true) | awk '{print $3}' | sort -u | paste -sd' ' -)"
    [[ -n "$failed" ]] || die "colcon build failed: $(tail -n1 "$log" 2>/dev/null); see ros2_ws/log/bootstrap-colcon.log"
    die "colcon build failed in package: $failed; see ros2_ws/log/latest_build/${failed%% *}/stdout_stderr.log"
}

mkdir -p "$BUILD_STAMPS"
echo "$FLAVOR" > "$BUILD_STAMPS/flavor"
for _pkg in "${CHANGED[@]}"; do echo "${KEYS[$_pkg]}" > "$BUILD_STAMPS/$_pkg"; done
say "ros2_ws built (${#CHANGED[@]} of ${#PACKAGES[@]} packages)"
