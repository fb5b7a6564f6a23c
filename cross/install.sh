#!/bin/sh
# Install sar-adapt from an unpacked bundle (cross/bundle.sh) on the robot.
#
#   sh install.sh [--user | --system] [--prefix DIR] [--enable] [--no-units]
#
# --user (default; no root needed), for the `nao` user:
#   binary      ~/.local/opt/sar-adapt/bin/sar-adapt (+ sar-adapt-launch.sh)
#   assets      ~/.local/opt/sar-adapt/share/sar-adapt/ (user models, shim, ...)
#   config      ~/.config/sar-adapt/sar-adapt.toml
#   Q-tables    ~/.local/share/sar-adapt/qtables/
#   units       ~/.config/systemd/user/
# --system (as root):
#   /opt/sar-adapt, /etc/sar-adapt/sar-adapt.toml, /var/lib/sar-adapt/qtables
#   (owned by nao), /etc/systemd/system
# --prefix DIR  installs the binary and assets there instead (the units are
#               rewritten to match); config, Q-tables and units stay put.
# --enable      also enable and start the units (systemctl), when it can.
# --no-units    do not install systemd units.
# DESTDIR=/stage  stages a --system install under /stage (packaging, tests).
#
# The shim's Python: on NAOqi 2.5 `qi` exists only for Python 2.7, so the
# installer finds the interpreter that imports it (SAR_ADAPT_PYTHONS, default
# "python2.7 python2 python python3", each as it is and with PYTHONPATH set to
# each of SAR_ADAPT_QI_PATHS, default NAOqi 2.5's
# /opt/aldebaran/lib/python2.7/site-packages) and writes it, and that
# PYTHONPATH when it was needed, into the shim's unit and the launcher.
# SAR_SHIM_PYTHON=/path/to/python chooses it by hand.
#
# The tablet page (assets/tablet, a NAOqi app) goes to the robot's apps
# folder, ~nao/.local/share/PackageManager/apps/sar-adapt/ (SAR_ADAPT_APPS_DIR
# to put it elsewhere), served at http://198.18.0.1/apps/sar-adapt/.
#
# A config (or Q-table) you changed is never overwritten: the default that was
# installed last time is recorded by checksum in <config dir>/.installed.sha256;
# when the file differs from it, the new default goes beside it as
# sar-adapt.toml.new. POSIX sh; needs only cp, mkdir, sed, and one of
# sha256sum, shasum, openssl or cksum.
set -eu

SRC=$(cd "$(dirname "$0")" && pwd)
mode=user
prefix=
enable=0
units=1

say() { printf '%s\n' "$*"; }
die() { printf 'install.sh: error: %s\n' "$*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case $1 in
        --user) mode=user ;;
        --system) mode=system ;;
        --prefix) [ $# -ge 2 ] || die "--prefix needs a directory"; shift; prefix=$1 ;;
        --prefix=*) prefix=${1#*=} ;;
        --enable) enable=1 ;;
        --no-units) units=0 ;;
        -h|--help) sed -n '2,25p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done

[ -x "$SRC/bin/sar-adapt" ] || die "$SRC/bin/sar-adapt is missing: run install.sh from an unpacked bundle"
VERSION=$(cat "$SRC/VERSION" 2>/dev/null || echo unknown)
DESTDIR=${DESTDIR:-}

if [ "$mode" = system ]; then
    if [ -z "$DESTDIR" ] && [ "$(id -u)" != 0 ]; then
        die "--system needs root (or run without it to install for $(id -un) under ~/.local)"
    fi
    def_prefix=/opt/sar-adapt
    PREFIX=${prefix:-$def_prefix}
    CONFDIR=/etc/sar-adapt
    DATADIR=/var/lib/sar-adapt
    UNITDIR=/etc/systemd/system
    UNITSRC=$SRC/systemd
    umask 022
else
    [ -n "${HOME:-}" ] || die "HOME is not set"
    def_prefix='%h/.local/opt/sar-adapt'
    PREFIX=${prefix:-$HOME/.local/opt/sar-adapt}
    CONFDIR=${XDG_CONFIG_HOME:-$HOME/.config}/sar-adapt
    DATADIR=${XDG_DATA_HOME:-$HOME/.local/share}/sar-adapt
    STATEDIR=${XDG_STATE_HOME:-$HOME/.local/state}/sar-adapt
    UNITDIR=${XDG_CONFIG_HOME:-$HOME/.config}/systemd/user
    UNITSRC=$SRC/systemd/user
    umask 077
fi
case $PREFIX in /*) ;; *) PREFIX=$(pwd)/$PREFIX ;; esac
QTDIR=$DATADIR/qtables
SUMS=$DESTDIR$CONFDIR/.installed.sha256

# --- helpers ------------------------------------------------------------------
sum_of() { # file -> checksum on stdout
    if command -v sha256sum >/dev/null 2>&1; then sha256sum < "$1" | sed 's/ .*//'
    elif command -v shasum >/dev/null 2>&1; then shasum -a 256 < "$1" | sed 's/ .*//'
    elif command -v openssl >/dev/null 2>&1; then openssl dgst -sha256 < "$1" | sed 's/.*= *//'
    else cksum < "$1" | sed 's/ .*//'
    fi
}
recorded() { # path -> checksum recorded for it, or nothing
    [ -f "$SUMS" ] || return 0
    while IFS=' ' read -r s p; do
        if [ "$p" = "$1" ]; then echo "$s"; return 0; fi
    done < "$SUMS"
}
record() { # path checksum
    mkdir -p "$(dirname "$SUMS")"
    if [ -f "$SUMS" ]; then
        while IFS=' ' read -r s p; do [ "$p" = "$1" ] || printf '%s %s\n' "$s" "$p"; done < "$SUMS" > "$SUMS.tmp"
    else
        : > "$SUMS.tmp"
    fi
    printf '%s %s\n' "$2" "$1" >> "$SUMS.tmp"
    mv -f "$SUMS.tmp" "$SUMS"
}
copy_atomic() { # src dst mode
    cp "$1" "$2.tmp.$$"
    chmod "$3" "$2.tmp.$$"
    mv -f "$2.tmp.$$" "$2"
}
# install_default SRC DST NEWPATH: install a default the user may edit.
# Replaced when absent, identical, or unchanged since the last install;
# otherwise kept, and the new default goes to NEWPATH.
install_default() {
    src=$1 dst=$DESTDIR$2 key=$2 newpath=$3
    new=$(sum_of "$src")
    mkdir -p "$(dirname "$dst")"
    if [ ! -f "$dst" ]; then
        copy_atomic "$src" "$dst" 644
        say "  installed $dst"
    else
        cur=$(sum_of "$dst")
        old=$(recorded "$key")
        if [ "$cur" = "$new" ]; then
            say "  unchanged $dst"
        elif [ -n "$old" ] && [ "$cur" = "$old" ]; then
            copy_atomic "$src" "$dst" 644
            say "  updated   $dst (you had not changed it)"
        else
            mkdir -p "$(dirname "$newpath")"
            copy_atomic "$src" "$newpath" 644
            say "  KEPT      $dst: it differs from the default installed before (your changes)."
            say "            The new default is at $newpath: compare and merge by hand."
            kept=$((kept + 1))
        fi
    fi
    record "$key" "$new"
}
# Unit files, with paths rewritten when they differ from the shipped ones.
esc() { printf '%s' "$1" | sed 's/[#&\\]/\\&/g'; }
install_unit() { # src dst
    if [ "$mode" = system ]; then
        sed -e "s#/opt/sar-adapt#$(esc "$PREFIX")#g" "$1" > "$2.tmp.$$"
    else
        sed -e "s#%h/\.local/opt/sar-adapt#$(esc "$PREFIX")#g" \
            -e "s#%h/\.config/sar-adapt#$(esc "$CONFDIR")#g" \
            -e "s#%h/\.local/share/sar-adapt#$(esc "$DATADIR")#g" "$1" > "$2.tmp.$$"
    fi
    case $(basename "$1") in
        sar-adapt-shim.service)
            if [ -n "$SHIM_PY" ]; then
                sed -e "s#^ExecStart=/usr/bin/python3 #ExecStart=$(esc "$SHIM_PY") #" "$2.tmp.$$" > "$2.tmp2.$$"
                mv -f "$2.tmp2.$$" "$2.tmp.$$"
            fi
            if [ -n "$SHIM_PYPATH" ]; then
                sed -e "s#^Environment=PYTHONDONTWRITEBYTECODE=1\$#&\\
Environment=PYTHONPATH=$(esc "$SHIM_PYPATH")#" "$2.tmp.$$" > "$2.tmp2.$$"
                mv -f "$2.tmp2.$$" "$2.tmp.$$"
            fi
            ;;
    esac
    chmod 644 "$2.tmp.$$"
    mv -f "$2.tmp.$$" "$2"
    say "  installed $2"
}

# The interpreter that imports NAOqi's `qi`, and the PYTHONPATH it needs.
SHIM_PY= SHIM_PYPATH=
find_shim_python() {
    if [ -n "${SAR_SHIM_PYTHON:-}" ]; then SHIM_PY=$SAR_SHIM_PYTHON; return 0; fi
    qi_paths=${SAR_ADAPT_QI_PATHS-/opt/aldebaran/lib/python2.7/site-packages}
    for cand in ${SAR_ADAPT_PYTHONS:-python2.7 python2 python python3}; do
        exe=$(command -v "$cand" 2>/dev/null) || continue
        if "$exe" -c 'import qi' >/dev/null 2>&1; then SHIM_PY=$exe; return 0; fi
        old_ifs=$IFS; IFS=:
        for qp in $qi_paths; do
            IFS=$old_ifs
            [ -d "$qp" ] || continue
            if PYTHONPATH=$qp${PYTHONPATH:+:$PYTHONPATH} "$exe" -c 'import qi' >/dev/null 2>&1; then
                SHIM_PY=$exe SHIM_PYPATH=$qp; return 0
            fi
        done
        IFS=$old_ifs
    done
    return 1
}

kept=0
say "Installing sar-adapt $VERSION ($mode) from $SRC"
if find_shim_python; then
    say "  the shim's Python: $SHIM_PY${SHIM_PYPATH:+ (PYTHONPATH=$SHIM_PYPATH)} (it imports NAOqi's qi)"
else
    say "  WARNING: no Python here imports NAOqi's qi (tried ${SAR_ADAPT_PYTHONS:-python2.7 python2 python python3},"
    say "           also with PYTHONPATH=${SAR_ADAPT_QI_PATHS-/opt/aldebaran/lib/python2.7/site-packages});"
    say "           the shim's unit keeps /usr/bin/python3: rerun with SAR_SHIM_PYTHON=/path/to/python"
fi

# --- binary and assets --------------------------------------------------------
P=$DESTDIR$PREFIX
mkdir -p "$P/bin" "$P/share/doc/sar-adapt"
copy_atomic "$SRC/bin/sar-adapt" "$P/bin/sar-adapt" 755
say "  installed $P/bin/sar-adapt"
if [ -f "$SRC/bin/sar-adapt-launch.sh" ]; then
    # The launcher gets the interpreter found above (its INSTALLED_* lines).
    sed -e "s#^INSTALLED_PYTHON=.*#INSTALLED_PYTHON=\"$(esc "$SHIM_PY")\"#" \
        -e "s#^INSTALLED_PYTHONPATH=.*#INSTALLED_PYTHONPATH=\"$(esc "$SHIM_PYPATH")\"#" \
        "$SRC/bin/sar-adapt-launch.sh" > "$P/bin/sar-adapt-launch.sh.tmp.$$"
    chmod 755 "$P/bin/sar-adapt-launch.sh.tmp.$$"
    mv -f "$P/bin/sar-adapt-launch.sh.tmp.$$" "$P/bin/sar-adapt-launch.sh"
fi
# Assets: the shipped tree, replaced whole (nothing in it is the user's).
rm -rf "$P/share/sar-adapt.new"
mkdir -p "$P/share/sar-adapt.new"
cp -R "$SRC/assets/." "$P/share/sar-adapt.new/"
cp -R "$SRC/systemd" "$P/share/sar-adapt.new/systemd"
rm -rf "$P/share/sar-adapt"
mv "$P/share/sar-adapt.new" "$P/share/sar-adapt"
say "  installed $P/share/sar-adapt/ (assets, shim, unit files)"
for d in "$SRC/doc/README.md" "$SRC/systemd/autoload/README.md" "$SRC/doc/LICENSE" "$SRC/doc/CITATION.cff"; do
    [ -f "$d" ] || continue
    case $d in */autoload/*) n=autoload.md ;; *) n=${d##*/} ;; esac
    cp "$d" "$P/share/doc/sar-adapt/$n"
done
# Man pages and shell completions (generated from the CLI by bundle.sh).
if [ -d "$SRC/share/man/man1" ]; then
    mkdir -p "$P/share/man/man1"
    cp "$SRC/share/man/man1/"*.1 "$P/share/man/man1/"
    say "  installed $P/share/man/man1/ (man sar-adapt)"
fi
if [ -d "$SRC/share/completions" ]; then
    mkdir -p "$P/share/bash-completion/completions" "$P/share/zsh/site-functions" "$P/share/fish/vendor_completions.d"
    cp "$SRC/share/completions/sar-adapt.bash" "$P/share/bash-completion/completions/sar-adapt"
    cp "$SRC/share/completions/_sar-adapt" "$P/share/zsh/site-functions/_sar-adapt"
    cp "$SRC/share/completions/sar-adapt.fish" "$P/share/fish/vendor_completions.d/sar-adapt.fish"
    say "  installed shell completions under $P/share/ (bash-completion, zsh, fish)"
fi

# --- the tablet page (a NAOqi app) ---------------------------------------------
if [ -d "$SRC/assets/tablet/html" ]; then
    if [ -n "${SAR_ADAPT_APPS_DIR:-}" ]; then
        APPS=$SAR_ADAPT_APPS_DIR
    elif [ "$mode" = system ]; then
        APPS=/home/nao/.local/share/PackageManager/apps
    else
        APPS=$HOME/.local/share/PackageManager/apps
    fi
    A=$DESTDIR$APPS/sar-adapt
    rm -rf "$A.new"
    mkdir -p "$A.new"
    cp -R "$SRC/assets/tablet/." "$A.new/"
    # The robot's web server reads it as another user: world-readable.
    chmod -R a+rX "$A.new"
    rm -rf "$A"
    mv "$A.new" "$A"
    if [ "$mode" = system ] && [ -z "$DESTDIR" ] && id nao >/dev/null 2>&1; then
        chown -R nao "$A" 2>/dev/null || say "  warning: could not chown $A to nao"
    fi
    say "  installed $A/ (the tablet page: http://198.18.0.1/apps/sar-adapt/index.html)"
fi

# --- config -----------------------------------------------------------------
mkdir -p "$DESTDIR$CONFDIR"
if [ -f "$SRC/assets/config/sar-adapt.toml" ]; then
    install_default "$SRC/assets/config/sar-adapt.toml" "$CONFDIR/sar-adapt.toml" "$DESTDIR$CONFDIR/sar-adapt.toml.new"
else
    say "  note: the bundle has no assets/config/sar-adapt.toml; no config installed"
fi

# --- Q-tables -----------------------------------------------------------------
mkdir -p "$DESTDIR$QTDIR"
nq=0
if [ -d "$SRC/assets/qtables" ]; then
    for q in "$SRC/assets/qtables"/*; do
        [ -f "$q" ] || continue
        n=$(basename "$q")
        # A changed table stays; the shipped one remains in share/sar-adapt/qtables.
        install_default "$q" "$QTDIR/$n" "$P/share/sar-adapt/qtables/$n"
        nq=$((nq + 1))
    done
fi
[ "$nq" -gt 0 ] || say "  note: the bundle ships no Q-tables (assets/qtables/)"
if [ "$mode" = system ]; then
    chmod 700 "$DESTDIR$DATADIR"
    if id nao >/dev/null 2>&1; then
        chown -R nao "$DESTDIR$DATADIR" 2>/dev/null || say "  warning: could not chown $DESTDIR$DATADIR to nao"
    else
        say "  warning: no user nao here: $DESTDIR$DATADIR stays owned by $(id -un) (systemd fixes it at start)"
    fi
else
    mkdir -p "$STATEDIR"
fi

# --- units --------------------------------------------------------------------
if [ "$units" = 1 ] && [ -d "$UNITSRC" ]; then
    mkdir -p "$DESTDIR$UNITDIR"
    for u in "$UNITSRC"/*.service "$UNITSRC"/*.path; do
        [ -f "$u" ] || continue
        install_unit "$u" "$DESTDIR$UNITDIR/$(basename "$u")"
    done
fi

# --- systemctl ------------------------------------------------------------------
if [ "$mode" = system ]; then SC="systemctl"; else SC="systemctl --user"; fi
UNITS="sar-adapt.service sar-adapt-shim.service sar-adapt-qtable.path"
reloaded=0
if [ "$units" = 1 ] && [ -z "$DESTDIR" ] && [ -z "${SAR_ADAPT_NO_SYSTEMCTL:-}" ] \
   && command -v systemctl >/dev/null 2>&1 && $SC show-environment >/dev/null 2>&1; then
    if $SC daemon-reload; then
        reloaded=1
        say "  ran: $SC daemon-reload"
        if [ "$enable" = 1 ]; then
            # shellcheck disable=SC2086
            $SC enable $UNITS && $SC restart sar-adapt.service sar-adapt-shim.service && $SC start sar-adapt-qtable.path \
                && say "  ran: $SC enable $UNITS; $SC restart sar-adapt.service sar-adapt-shim.service"
        fi
    fi
fi

say ""
say "Done: sar-adapt $VERSION in $P"
[ "$kept" -eq 0 ] || say "$kept file(s) you changed were kept; see the .new / shipped copies above."
say ""
if [ "$mode" = system ]; then
    say "Start it (as root):"
    [ "$reloaded" = 1 ] || say "  systemctl daemon-reload"
    say "  systemctl enable --now $UNITS"
    say "  journalctl -u sar-adapt -f"
else
    say "Start it with systemd (as $(id -un 2>/dev/null || echo nao)):"
    say "  loginctl enable-linger $(id -un 2>/dev/null || echo nao)    # once, as root, to start at boot without a login"
    [ "$reloaded" = 1 ] || say "  systemctl --user daemon-reload"
    say "  systemctl --user enable --now $UNITS"
    say "  journalctl --user -u sar-adapt -f"
    say "Without a systemd user instance, add this line under [program] in"
    say "/home/nao/naoqi/preferences/autoload.ini (see $P/share/doc/sar-adapt/autoload.md):"
    say "  $P/bin/sar-adapt-launch.sh"
    say "or start it now by hand: $P/bin/sar-adapt-launch.sh start"
fi
