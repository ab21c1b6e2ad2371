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

die() {
    echo "bootstrap: error: $*" >&2
    npm_join 2>/dev/null || true
    [[ -z "${COMPILE_PID:-}" ]] || kill "$COMPILE_PID" 2>/dev/null || true
    exit 1
}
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
# --without-pip: the venv module's own pip install (ensurepip: pip, and on 3.11 setuptools,
# installed by pip with their byte code compiled) was 9 s of a fresh clone's first 13 s.
# pip goes in below, with uv, from the very wheel ensurepip would have installed (ensure_pip).
WANT_VENV="$MODE python$PYVER"
if [[ ! -x "$VENV/bin/python" ]]; then
    say "creating .venv with $PY (Python $PYVER, mode $MODE)"
    venv_args=(--without-pip)
    [[ -n "$ROS_PREFIX" ]] && venv_args+=(--system-site-packages)
    "$PY" -m venv "${venv_args[@]}" "$VENV" || die "could not create .venv with $PY"
    mkdir -p "$STAMPS"
    echo "$WANT_VENV" > "$STAMPS/venv"
fi
VPY="$VENV/bin/python"
SITE="$VENV/lib/python$PYVER/site-packages"

# pip_wheel: the pip wheel of the interpreter's ensurepip (what `python -m venv` installs)
pip_wheel() {
    "$VPY" -c 'import ensurepip, os
p = ensurepip._get_packages()["pip"]
bundled = os.path.join(os.path.dirname(ensurepip.__file__), "_bundled")
print(p.wheel_path or os.path.join(bundled, p.wheel_name))' 2>/dev/null || true
}
has_pip() { [[ -f "$SITE/pip/__init__.py" ]]; }
# ensure_pip: pip in the venv, as `python -m venv` would have put it there (the pip fallback,
# pip check and the user's own `pip install` need it): uv installs the ensurepip wheel (0.5 s),
# else ensurepip itself
ensure_pip() {
    has_pip && return 0
    local whl
    whl="$(pip_wheel)"
    if [[ -f "$whl" && -x "$VENV/bin/uv" ]] && "$VENV/bin/uv" pip install --python "$VPY" \
            --no-deps "$whl" >> "$STAMPS/ensurepip.log" 2>&1; then
        return 0
    fi
    "$VPY" -m ensurepip --default-pip >> "$STAMPS/ensurepip.log" 2>&1 \
        || die "could not install pip into .venv: $(tail -n1 "$STAMPS/ensurepip.log"); see" \
            "$STAMPS/ensurepip.log"
}
# run_pip ARGS...: the venv's pip; before ensure_pip, pip run from its wheel (a wheel runs as
# `python pip.whl/pip`), which installs uv without first installing pip
run_pip() {
    local whl
    if ! has_pip; then
        whl="$(pip_wheel)"
        if [[ -f "$whl" ]]; then
            "$VPY" "$whl/pip" "$@"
            return
        fi
        ensure_pip
    fi
    "$VPY" -m pip "$@"
}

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
    # DUALSTAGE_INSTALLER=pip. --link-mode hardlink (uv's default on Linux; copy where the
    # cache is on another file system): no copy of the ~660 MB of files (4-20 s). The venv's
    # files are then the cache's: nothing here may write into one in place
    # (repair_cmake_paths.py writes a new file and renames it over the old).
    UV_PIN="$(grep -m1 -oE '^uv==[^ ;]+' "$REQ" || true)"
    installed=""
    if [[ -n "$UV_PIN" && "${DUALSTAGE_INSTALLER:-uv}" != "pip" ]]; then
        say "installing pinned packages from requirements.lock with $UV_PIN ($PIN_COUNT pins;" \
            "log .venv/.dualstage/uv.log)"
        uv_args=(pip install --python "$VPY" --no-deps --link-mode hardlink)
        [[ $FORCE == 1 ]] && uv_args+=(--reinstall)
        if [[ "$("$VENV/bin/uv" --version 2>/dev/null | cut -d' ' -f2)" != "${UV_PIN#uv==}" ]] \
                && ! run_pip install --disable-pip-version-check --no-deps \
                    --progress-bar off "$UV_PIN" > "$STAMPS/uv.log" 2>&1; then
            say "  $UV_PIN could not be installed ($(grep -m1 '^ERROR' "$STAMPS/uv.log" \
                | cut -c1-120)): installing with pip instead"
        elif ensure_pip && run_with_progress "$STAMPS/uv.log" uv_status \
                "$VENV/bin/uv" "${uv_args[@]}" -r "$REQ"; then
            installed=uv
        else
            say "  uv failed ($(grep -m1 -E '^(error|  Caused by)' "$STAMPS/uv.log" \
                | cut -c1-120)): installing with pip instead"
        fi
    fi
    if [[ -z "$installed" ]]; then
        ensure_pip
        install_with_pip
    fi
    if [[ -z "$ROS_PREFIX" ]]; then
        # every pin's requirements met by the pins (uv's check: 0.1 s; pip's 1.7 s, most of
        # it compiling pip's own modules where PYTHONDONTWRITEBYTECODE is set)
        if [[ "$installed" == uv ]]; then
            check=("$VENV/bin/uv" pip check --python "$VPY")
        else
            check=("$VPY" -m pip check)
        fi
        "${check[@]}" > "$STAMPS/pip-check.log" 2>&1 \
            || die "inconsistent pins in requirements.lock:" \
                "$(grep -v -m1 -E '^(Using|Checked)' "$STAMPS/pip-check.log"); run make lock"
        "$VPY" "$ROOT/tools/repair_cmake_paths.py" "$VENV" || die "repairing CMake paths failed"
    fi
    echo "$DEPS_KEY" > "$STAMPS/deps"
else
    say "pinned packages up to date"
fi

npm_join

# --- byte code ----------------------------------------------------------------------------
# pip compiles the installed modules to byte code; uv does not by default. Where
# PYTHONDONTWRITEBYTECODE is set (as on the machines here) Python never caches a compiled
# module, so every process compiled its imports again: `import numpy, scipy.linalg, rclpy,
# ...` took 4.4 s of CPU instead of 1.5 s, in each test and node process (tests/
# test_nodes_bad_input.py + test_core_imports.py: 24 s -> 11 s), and the colcon build below
# (setuptools four times per ament_python package, empy and lark in each of ten rosidl
# generators) 21 s of CPU more. So: the build tools' modules first (5 s of CPU), everything
# else in the background (nice; 19 s of CPU, partly in the cores the colcon build's serial
# parts leave idle), joined before bootstrap ends. Unlike pip, the wheels' own test suites
# (*/test/*, */tests/*: 2,050 of 6,567 files, 18 s of CPU) are left as source: no process
# here imports them. Writes are atomic (py_compile: a new file renamed into place), so a
# process importing a module meanwhile reads either the source or a whole .pyc, and a file
# shared with uv's cache by a hard link is never written. DUALSTAGE_COMPILE=tools: only the
# build tools' modules; DUALSTAGE_COMPILE=0: none.
COMPILE_PID=""
COMPILE_KEY="$DEPS_KEY ${DUALSTAGE_COMPILE:-all}"
compile_join() {
    if [[ -n "${COMPILE_PID:-}" ]]; then
        wait "$COMPILE_PID" && echo "$COMPILE_KEY" > "$STAMPS/compiled"
        COMPILE_PID=""
    fi
}
if [[ "${DUALSTAGE_COMPILE:-1}" != 0 && -d "$SITE" \
      && ( $FORCE == 1 || "$(cat "$STAMPS/compiled" 2>/dev/null)" != "$COMPILE_KEY" ) ]]; then
    build_tools=()
    for _m in setuptools pkg_resources _distutils_hack 'colcon*' catkin_pkg em.py lark \
            'rosidl_*' 'ament_*' packaging yaml docutils pyparsing dateutil; do
        for _p in "$SITE"/$_m; do [[ -e "$_p" ]] && build_tools+=("$_p"); done
    done
    if [[ "${DUALSTAGE_COMPILE:-all}" == tools ]]; then _rest=''; else
        _rest=' now, the rest beside the build'; fi
    say "compiling .venv's modules to byte code (build tools$_rest; log" \
        ".venv/.dualstage/compile.log)"
    # A file that does not compile (a wheel's Python 2 test data) is listed in the log and
    # skipped, as pip does; the module itself then works as before, from source.
    # (-x: a regex over the whole path, so anchored at the venv's site-packages)
    no_tests="^$(sed 's/[][\.*^$+?(){}|]/\\&/g' <<< "$SITE")/(.*/)?tests?/"
    compile_all() {
        "$VPY" -m compileall -q -j "$(nproc)" -x "$no_tests" "$@" >> "$STAMPS/compile.log" \
            2>&1 || true
    }
    : > "$STAMPS/compile.log"
    (( ${#build_tools[@]} == 0 )) || compile_all "${build_tools[@]}"
    if [[ "${DUALSTAGE_COMPILE:-all}" == tools ]]; then
        echo "$COMPILE_KEY" > "$STAMPS/compiled"
    else
        ( renice -n 10 -p "$BASHPID" > /dev/null 2>&1 || true; compile_all "$SITE" ) &
        COMPILE_PID=$!
    fi
fi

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
# The CMake generator: Ninja where `ninja` is on PATH (the message package's build: 70 instead
# of 80 s of CPU, 80 instead of 92 s of wall at load 6.5; the same compile commands and
# installed files), else CMake's default (Makefiles). A CMake build folder made with the
# other generator is removed (CMake refuses to switch in place).
if command -v ninja > /dev/null 2>&1; then CMAKE_GENERATOR_NAME=Ninja; else
    CMAKE_GENERATOR_NAME=default; fi
pkg_key() {
    local files gen=""
    if grep -q '<build_type>ament_python</build_type>' "$ROOT/$1/package.xml"; then
        files=(-path "$1/setup.py" -o -path "$1/setup.cfg" -o -path "$1/package.xml" \
               -o -path "$1/resource/*")
    else
        files=(-true)
        gen=" $CMAKE_GENERATOR_NAME"
    fi
    (cd "$ROOT" && find "$1" -type f \( "${files[@]}" \) ! -path '*/__pycache__/*' \
        ! -name '*.pyc' ! -path '*.egg-info/*' -print0 \
        | LC_ALL=C sort -z | xargs -0 sha256sum; echo "$DEPS_KEY $FLAVOR$gen") | sha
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
    compile_join
    exit 0
fi

# Two colcon runs side by side when both kinds changed. The ament_python packages need no
# interface package to build (a symlinked setup.py develop; dualstage_msgs is only their
# exec_depend), but colcon orders them after it and leaves one core idle through its serial
# parts (CMake configure, the rosidl generators' chain, install): so the ament_python ones
# build in a second colcon beside it, which ignores the CMake packages being built (the
# installed files are the same, share/colcon-core/packages/* still lists every dependency).
# A package with a build dependency on a CMake package being built waits for it (one run).
CMAKE_CHANGED=()
PYTHON_CHANGED=()
for _pkg in "${CHANGED[@]}"; do
    if grep -q '<build_type>ament_python</build_type>' "$ROOT/$_pkg/package.xml"; then
        PYTHON_CHANGED+=("$_pkg")
    else
        CMAKE_CHANGED+=("$_pkg")
    fi
done
if (( ${#CMAKE_CHANGED[@]} && ${#PYTHON_CHANGED[@]} )); then
    for _pkg in "${PYTHON_CHANGED[@]}"; do
        for _dep in "${CMAKE_CHANGED[@]}"; do
            if grep -qE "<(build_depend|depend|build_export_depend)>$_dep<" \
                    "$ROOT/$_pkg/package.xml"; then
                PYTHON_CHANGED=()  # one run: colcon orders them
                break 2
            fi
        done
    done
fi

for _pkg in "${CMAKE_CHANGED[@]}"; do
    _cache="$WS/build/$_pkg/CMakeCache.txt"
    [[ -f "$_cache" ]] || continue
    _was="$(grep -m1 '^CMAKE_GENERATOR:INTERNAL=' "$_cache" | cut -d= -f2)"
    if [[ ( "$CMAKE_GENERATOR_NAME" == Ninja && "$_was" != Ninja ) \
          || ( "$CMAKE_GENERATOR_NAME" != Ninja && "$_was" == Ninja ) ]]; then
        rm -rf "${WS:?}/build/$_pkg"
    fi
done

say "colcon build: ${CHANGED[*]}"
export VIRTUAL_ENV="$VENV"
export PATH="$VENV/bin:$PATH"
# drop this repo's own entries (a sourced env.sh: stale overlay), keep the rest
filter() {
    tr ':' '\n' <<< "${1:-}" | { grep -v -e "^$ROOT/" -e "^$ROOT\$" -e '^$' || true; } \
        | paste -sd: -
}
for _var in AMENT_PREFIX_PATH CMAKE_PREFIX_PATH PYTHONPATH LD_LIBRARY_PATH; do
    _val="$(filter "${!_var:-}")"
    if [[ -n "$_val" ]]; then export "$_var=$_val"; else unset "$_var"; fi
done
unset COLCON_PREFIX_PATH
# colcon's default make flags are -jN -lN: the load limit makes the message package's ~70
# compiles run one at a time whenever other work loads the machine (2.5 min instead of
# under one). -jN alone; this also drops the flags of an outer `make` (its variables).
export MAKEFLAGS="-j$(nproc)"
export CMAKE_BUILD_PARALLEL_LEVEL="$(nproc)"  # the same for Ninja (its default: cores + 2)
if [[ -z "$ROS_PREFIX" ]]; then
    # ROS 2 from wheels: the venv is the only underlay
    export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    export AMENT_PREFIX_PATH="$VENV"
    export CMAKE_PREFIX_PATH="$VENV"
fi
cd "$WS"
mkdir -p log

# colcon_run LOG_BASE PACKAGE_ARGS...: one colcon build. `python -m colcon` so that setup.py
# runs on the venv's interpreter and the installed executables get its shebang (a system
# colcon would give them /usr/bin/python3). Workers: at least 4: the ament_python packages
# are a chain common -> {bag, fine, governor, mpc} -> sim -> bringup of mostly waiting
# (setup.py start-up, colcon's environment scripts), whose 4-wide level would take two
# rounds with one worker per core (issue 17.4)
colcon_run() {
    local log_base="$1" workers=$(( $(nproc) > 4 ? $(nproc) : 4 ))
    shift
    "$VENV/bin/python" -m colcon --log-base "$log_base" build --symlink-install "$@" \
        --executor parallel --parallel-workers "$workers" \
        --event-handlers console_cohesion- console_start_end+ summary+ \
        --cmake-args -DBUILD_TESTING=OFF "-DPython3_EXECUTABLE=$VENV/bin/python" \
        "${GENERATOR_ARGS[@]}"
}
GENERATOR_ARGS=()
[[ "$CMAKE_GENERATOR_NAME" != Ninja ]] || GENERATOR_ARGS=(-G Ninja)
# colcon_status: the packages being built in every run, and how many are done
colcon_status() {
    local started finished busy
    started="$(cat "${COLCON_LOGS[@]}" 2>/dev/null | grep -oE '^Starting +>>> [A-Za-z0-9_]+' \
        | awk '{print $3}' | sort -u || true)"
    finished="$(cat "${COLCON_LOGS[@]}" 2>/dev/null | grep -oE '^Finished +<<< [A-Za-z0-9_]+' \
        | awk '{print $3}' | sort -u || true)"
    busy="$(comm -23 <(echo "$started") <(echo "$finished") | paste -sd' ' - | sed 's/ /, /g')"
    echo "colcon: ${busy:+building $busy }($(grep -c . <<< "$finished" || true) of" \
        "${#CHANGED[@]} built)"
}

set +e
PY_PID=""
COLCON_LOGS=(log/bootstrap-colcon.log)
if (( ${#CMAKE_CHANGED[@]} && ${#PYTHON_CHANGED[@]} )); then
    COLCON_LOGS+=(log/bootstrap-colcon-python.log)
    colcon_run log/python --packages-select "${PYTHON_CHANGED[@]}" \
        --packages-ignore "${CMAKE_CHANGED[@]}" > log/bootstrap-colcon-python.log 2>&1 &
    PY_PID=$!
    run_with_progress log/bootstrap-colcon.log colcon_status \
        colcon_run log --packages-select "${CMAKE_CHANGED[@]}"
    rc=$?
    wait "$PY_PID"
    py_rc=$?
    RUNS=("$rc log/bootstrap-colcon.log log ${CMAKE_CHANGED[*]}"
          "$py_rc log/bootstrap-colcon-python.log log/python ${PYTHON_CHANGED[*]}")
else
    run_with_progress log/bootstrap-colcon.log colcon_status \
        colcon_run log --packages-select "${CHANGED[@]}"
    rc=$?
    RUNS=("$rc log/bootstrap-colcon.log log ${CHANGED[*]}")
fi
set -e
grep -hE -e '^(Starting|Finished|Failed|Aborted) +[<>]{3}|^Summary:' \
    -e '^  [0-9]+ packages? (failed|aborted)' "${COLCON_LOGS[@]}" | sed 's/^/  /' || true

# stamps of the runs that succeeded; a failed run's packages are built again next time
mkdir -p "$BUILD_STAMPS"
echo "$FLAVOR" > "$BUILD_STAMPS/flavor"
errors=()
for _run in "${RUNS[@]}"; do
    read -r _rc _log _base _pkgs <<< "$_run"
    read -ra _pkgs <<< "$_pkgs"
    if [[ $_rc == 0 ]]; then
        for _pkg in "${_pkgs[@]}"; do echo "${KEYS[$_pkg]}" > "$BUILD_STAMPS/$_pkg"; done
        continue
    fi
    for _pkg in "${_pkgs[@]}"; do rm -f "$BUILD_STAMPS/$_pkg"; done  # partial installs
    if grep -q 'No module named colcon' "$_log" 2>/dev/null; then
        die "colcon not found by $VENV/bin/python; is colcon-common-extensions installed?"
    fi
    failed="$( (grep -o 'Failed *<<< [A-Za-z0-9_]*' "$_log" || true) | awk '{print $3}' \
        | sort -u | paste -sd' ' -)"
    if [[ -n "$failed" ]]; then
        _see="ros2_ws/$_base/latest_build/${failed%% *}/stdout_stderr.log"
        errors+=("colcon build failed in package: $failed; see $_see")
    else
        errors+=("colcon build failed: $(tail -n1 "$_log" 2>/dev/null); see ros2_ws/$_log")
    fi
done
if (( ${#errors[@]} )); then
    (( ${#errors[@]} == 1 )) || die "${errors[0]}; also ${errors[1]}"
    die "${errors[0]}"
fi
say "ros2_ws built (${#CHANGED[@]} of ${#PACKAGES[@]} packages)"
compile_join
