#!/bin/sh
# sar-adapt launcher for a robot without a systemd user instance.
# NAOqi starts it at boot from /home/nao/naoqi/preferences/autoload.ini
# (see README.md beside this file). It starts the daemon and the NAOqi shim in
# the background, each in a restart-on-exit loop, and returns at once.
#
#   sar-adapt-launch.sh [start]   start both (does nothing for one already running)
#   sar-adapt-launch.sh stop      stop both loops and their processes
#   sar-adapt-launch.sh restart
#   sar-adapt-launch.sh status
#
# Logs and pid files: ~/.local/state/sar-adapt/ (daemon.log, shim.log,
# launcher.log; a log over 1 MB is moved to .1 when its process restarts).
# Environment (all optional):
#   SAR_ADAPT_PREFIX   install prefix (default: the directory above this script's bin/)
#   SAR_ADAPT_CONFIG   config file (default ~/.config/sar-adapt/sar-adapt.toml)
#   SAR_SHIM_PYTHON    interpreter for the shim (default: the one install.sh
#                      found importing NAOqi's qi, else python3, else python)
#   ~/.config/sar-adapt/shim.env (KEY=value lines, as for systemd's EnvironmentFile=)
#   is read first and exported, e.g. PYTHONPATH=/opt/aldebaran/lib/python2.7/site-packages
# POSIX sh: runs with busybox sh or bash on NAOqi OS.

: "${HOME:=/home/nao}"
here=$(cd "$(dirname "$0")" && pwd)
PREFIX=${SAR_ADAPT_PREFIX:-$(cd "$here/.." && pwd)}
CONFIG=${SAR_ADAPT_CONFIG:-$HOME/.config/sar-adapt/sar-adapt.toml}
STATE=${XDG_STATE_HOME:-$HOME/.local/state}/sar-adapt
QTABLES=${XDG_DATA_HOME:-$HOME/.local/share}/sar-adapt/qtables
BIN=$PREFIX/bin/sar-adapt
SHIM=$PREFIX/share/sar-adapt/shim/sar_shim.py
# KEY=value lines, the format of systemd's EnvironmentFile=: every one is exported.
if [ -f "$HOME/.config/sar-adapt/shim.env" ]; then
    set -a
    # shellcheck disable=SC1091
    . "$HOME/.config/sar-adapt/shim.env"
    set +a
fi

umask 077
mkdir -p "$STATE" "$QTABLES" || exit 1

# Runtime dir for the ipc sockets: XDG_RUNTIME_DIR when there is one, else a
# private directory in /tmp that must belong to us.
if [ -n "${XDG_RUNTIME_DIR:-}" ] && [ -d "$XDG_RUNTIME_DIR" ]; then
    RUNTIME=$XDG_RUNTIME_DIR/sar-adapt
else
    RUNTIME=/tmp/sar-adapt-$(id -u)
fi
mkdir -p "$RUNTIME" 2>/dev/null
if [ ! -d "$RUNTIME" ] || [ ! -O "$RUNTIME" ]; then
    echo "sar-adapt-launch: $RUNTIME is missing or not ours" >&2
    exit 1
fi
chmod 700 "$RUNTIME"

export STATE_DIRECTORY="$STATE" RUNTIME_DIRECTORY="$RUNTIME"

log() { echo "$(date '+%Y-%m-%d %H:%M:%S') $*" >> "$STATE/launcher.log"; }

rotate() { # file
    if [ -f "$1" ] && [ "$(wc -c < "$1")" -gt 1048576 ]; then mv -f "$1" "$1.1"; fi
}

alive() { # pidfile
    [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null
}

# supervise NAME CMD...: run CMD again whenever it exits; a quick exit
# (under 30 s) doubles the pause, up to 60 s. Runs in the background.
supervise() {
    name=$1; shift
    (
        trap '' HUP
        trap 'kill "$child" 2>/dev/null; rm -f "$STATE/$name.pid" "$STATE/$name.child"; exit 0' TERM INT
        pause=2
        while :; do
            rotate "$STATE/$name.log"
            started=$(date +%s)
            "$@" >> "$STATE/$name.log" 2>&1 < /dev/null &
            child=$!
            echo "$child" > "$STATE/$name.child"
            log "$name: started pid $child: $*"
            wait "$child"
            rc=$?
            : > "$STATE/$name.child"
            ran=$(( $(date +%s) - started ))
            if [ "$ran" -ge 30 ]; then pause=2; elif [ "$pause" -lt 60 ]; then pause=$((pause * 2)); fi
            log "$name: exited with status $rc after ${ran}s; restarting in ${pause}s"
            sleep "$pause" &
            wait $!
        done
    ) < /dev/null >> "$STATE/launcher.log" 2>&1 &
    echo $! > "$STATE/$name.pid"
}

start_one() { # name cmd...
    name=$1
    if alive "$STATE/$name.pid"; then
        echo "sar-adapt-launch: $name already running (supervisor pid $(cat "$STATE/$name.pid"))"
        return 0
    fi
    supervise "$@"
    echo "sar-adapt-launch: $name started (supervisor pid $(cat "$STATE/$name.pid"), log $STATE/$name.log)"
}

stop_one() { # name
    name=$1
    if alive "$STATE/$name.pid"; then
        kill "$(cat "$STATE/$name.pid")" 2>/dev/null
        log "$name: stopped"
        echo "sar-adapt-launch: $name stopped"
    else
        echo "sar-adapt-launch: $name not running"
    fi
    # The child, in case the supervisor was killed hard.
    if [ -s "$STATE/$name.child" ]; then kill "$(cat "$STATE/$name.child")" 2>/dev/null; fi
    rm -f "$STATE/$name.pid" "$STATE/$name.child"
}

# Written by install.sh: the interpreter that imports NAOqi's qi, and the
# PYTHONPATH it needs (NAOqi 2.5: Python 2.7, /opt/aldebaran/lib/python2.7/site-packages).
INSTALLED_PYTHON=""
INSTALLED_PYTHONPATH=""
if [ -n "$INSTALLED_PYTHONPATH" ]; then
    export PYTHONPATH="$INSTALLED_PYTHONPATH${PYTHONPATH:+:$PYTHONPATH}"
fi

python_for_shim() {
    if [ -n "${SAR_SHIM_PYTHON:-}" ]; then echo "$SAR_SHIM_PYTHON"; return; fi
    if [ -n "$INSTALLED_PYTHON" ]; then echo "$INSTALLED_PYTHON"; return; fi
    for p in python3 python; do
        if command -v "$p" >/dev/null 2>&1; then command -v "$p"; return; fi
    done
    echo python3
}

start() {
    if [ ! -x "$BIN" ]; then
        echo "sar-adapt-launch: $BIN is missing: run install.sh first" >&2
        exit 1
    fi
    start_one daemon "$BIN" run --config "$CONFIG" --qtable-dir "$QTABLES"
    if [ -f "$SHIM" ]; then
        start_one shim "$(python_for_shim)" "$SHIM"
    else
        echo "sar-adapt-launch: $SHIM not installed: starting the daemon only" >&2
        log "shim: $SHIM missing, not started"
    fi
}

status() {
    for name in daemon shim; do
        if alive "$STATE/$name.pid"; then
            echo "$name: running (supervisor $(cat "$STATE/$name.pid"), process $(cat "$STATE/$name.child" 2>/dev/null))"
        else
            echo "$name: stopped"
        fi
    done
}

case ${1:-start} in
    start) start ;;
    stop) stop_one shim; stop_one daemon ;;
    restart) stop_one shim; stop_one daemon; sleep 1; start ;;
    status) status ;;
    *) echo "usage: $0 [start|stop|restart|status]" >&2; exit 2 ;;
esac
