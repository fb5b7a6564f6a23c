#!/usr/bin/env bash
# Build sar-adapt for Pepper's head (32-bit Intel Atom, NAOqi OS 2.5):
# i686-unknown-linux-gnu, statically linked (no dependency on the robot's old
# glibc), tuned for Silvermont, release profile, stripped.
#
#   cross/build.sh [--install-toolchain] [--toolchain auto|rustup|debian]
#                  [--pie] [--print-path] [-- EXTRA CARGO ARGS]
#
# Toolchain, in this order (or as --toolchain / SAR_CROSS_TOOLCHAIN says):
#   rustup  when `rustup target list --installed` lists i686-unknown-linux-gnu
#   debian  Debian 12's rustc-web/cargo-web (/usr/bin/rustc, /usr/bin/cargo)
#           with the i386 std from libstd-rust-web-dev:i386
# Linking needs a 32-bit C toolchain with static libc (gcc-multilib).
# --install-toolchain (implied when CI is set) apt-installs what is missing.
#
# Output: the LAST line on stdout is the path of the binary, by default
#   target/cross/i686-unknown-linux-gnu/release/sar-adapt
# (SAR_CROSS_TARGET_DIR overrides target/cross; the host's CARGO_TARGET_DIR is
# ignored on purpose, so the cross build never shares a target dir with the
# host build). Everything else goes to stderr.
#
# Environment knobs:
#   SAR_CROSS_TARGET_DIR  cargo target dir (default <repo>/target/cross)
#   SAR_CROSS_TARGET_CPU  -C target-cpu (default silvermont; Pepper's Atom E3845)
#   SAR_CROSS_RUSTFLAGS   extra rustflags appended to ours
#   SAR_CROSS_JOBS        cargo -j (default: cargo's own)
set -euo pipefail

TARGET=i686-unknown-linux-gnu
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT_DIR=${SAR_CROSS_TARGET_DIR:-$ROOT/target/cross}
BIN=$OUT_DIR/$TARGET/release/sar-adapt
CPU=${SAR_CROSS_TARGET_CPU:-silvermont}
APT_PKGS="rustc-web cargo-web libstd-rust-web-dev:i386 gcc-multilib"
APT_CMD="dpkg --add-architecture i386 && apt-get update && apt-get install -y --no-install-recommends $APT_PKGS"
MAX_SIZE=$((8 * 1024 * 1024))

install=0
[ -n "${CI:-}" ] && [ "${CI}" != "false" ] && [ "${CI}" != "0" ] && install=1
toolchain=${SAR_CROSS_TOOLCHAIN:-auto}
pie=0
extra=()

say() { printf 'build.sh: %s\n' "$*" >&2; }
die() { printf 'build.sh: error: %s\n' "$*" >&2; exit 1; }
usage() { sed -n '2,26p' "$0" | sed 's/^# \{0,1\}//' >&2; }

while [ $# -gt 0 ]; do
    case $1 in
        --install-toolchain) install=1 ;;
        --no-install-toolchain) install=0 ;;
        --toolchain) shift; toolchain=${1:?--toolchain needs auto, rustup or debian} ;;
        --toolchain=*) toolchain=${1#*=} ;;
        --pie) pie=1 ;;
        --print-path) echo "$BIN"; exit 0 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; extra=("$@"); break ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done
case $toolchain in auto|rustup|debian) ;; *) die "--toolchain must be auto, rustup or debian, not '$toolchain'" ;; esac

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"
    elif command -v sudo >/dev/null 2>&1; then sudo "$@"
    else die "need root to run: $*"
    fi
}

apt_install() { # packages...
    local t0 t1
    t0=$(date +%s)
    if ! dpkg --print-foreign-architectures | grep -qx i386; then
        say "adding dpkg architecture i386"
        as_root dpkg --add-architecture i386
    fi
    say "apt-get update"
    as_root apt-get update -q >&2
    say "apt-get install -y --no-install-recommends $*"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" >&2
    t1=$(date +%s)
    say "toolchain install took $((t1 - t0)) s"
}

# --- which rust toolchain -------------------------------------------------
rustup_has_target() {
    command -v rustup >/dev/null 2>&1 && rustup target list --installed 2>/dev/null | grep -qx "$TARGET"
}
# A rustc that has the i686 std: its target-libdir holds libstd-*.rlib.
rustc_has_std() { # rustc
    local d
    d=$("$1" --print target-libdir --target "$TARGET" 2>/dev/null) || return 1
    ls "$d"/libstd-*.rlib >/dev/null 2>&1
}
debian_ok() { [ -x /usr/bin/rustc ] && [ -x /usr/bin/cargo ] && rustc_has_std /usr/bin/rustc; }
# 32-bit C toolchain able to link a static program (libc6-dev-i386, lib32gcc).
cc_ok() {
    local tmp rc
    command -v cc >/dev/null 2>&1 || return 1
    tmp=$(mktemp -d)
    printf 'int main(void){return 0;}\n' > "$tmp/t.c"
    cc -m32 -static "$tmp/t.c" -o "$tmp/t" >/dev/null 2>&1 && rc=0 || rc=1
    rm -rf "$tmp"
    return $rc
}

choose() {
    case $toolchain in
        rustup) rustup_has_target && echo rustup ;;
        debian) debian_ok && echo debian ;;
        auto) if rustup_has_target; then echo rustup; elif debian_ok; then echo debian; fi ;;
    esac
}

chosen=$(choose || true)
if [ -z "$chosen" ] && [ "$install" = 1 ] && [ "$toolchain" != rustup ]; then
    apt_install $APT_PKGS
    toolchain=debian
    chosen=$(choose || true)
fi
if [ -z "$chosen" ]; then
    say "no Rust toolchain with the $TARGET standard library was found (--toolchain $toolchain)."
    if [ "$toolchain" != debian ]; then
        say "  rustup: 'rustup target list --installed' does not list $TARGET"
    fi
    if [ "$toolchain" != rustup ]; then
        say "  debian: /usr/bin/rustc + /usr/bin/cargo with the i386 std (libstd-rust-web-dev:i386) missing"
    elif debian_ok; then
        say "  Debian's toolchain is installed: use --toolchain debian (or auto)"
    fi
    say "install Debian's (Debian 12 bookworm, rustc 1.96 from bookworm-security), as root:"
    say "  $APT_CMD"
    say "or run: cross/build.sh --install-toolchain"
    say "(with internet access to static.rust-lang.org, 'rustup target add $TARGET' also works)"
    exit 1
fi
if ! cc_ok; then
    if [ "$install" = 1 ]; then
        apt_install gcc-multilib
        cc_ok || die "'cc -m32 -static' still cannot link a program after installing gcc-multilib"
    else
        say "the 32-bit C toolchain is missing ('cc -m32 -static' cannot link; it comes with gcc-multilib)."
        say "install it, as root:  apt-get install -y gcc-multilib   (or run cross/build.sh --install-toolchain)"
        exit 1
    fi
fi

if [ "$chosen" = rustup ]; then
    CARGO_BIN=$(rustup which cargo)
    RUSTC_BIN=$(rustup which rustc)
else
    # Debian's cargo AND Debian's rustc: rustup's rustc has no i386 std here.
    CARGO_BIN=/usr/bin/cargo
    RUSTC_BIN=/usr/bin/rustc
fi

# MSRV check against Cargo.toml's rust-version.
msrv=$(sed -n 's/^rust-version *= *"\([0-9.]*\)".*/\1/p' "$ROOT/Cargo.toml" | head -n 1)
have=$("$RUSTC_BIN" --version | awk '{print $2}')
if [ -n "$msrv" ]; then
    lowest=$(printf '%s\n%s\n' "$msrv" "$have" | sort -t. -k1,1n -k2,2n -k3,3n | head -n 1)
    [ "$lowest" = "$msrv" ] || die "$RUSTC_BIN is $have, older than the crate's rust-version $msrv"
fi
say "toolchain: $chosen ($("$RUSTC_BIN" --version); $("$CARGO_BIN" --version))"

# --- build ------------------------------------------------------------------
flags="-C target-feature=+crt-static -C target-cpu=$CPU"
[ "$pie" = 1 ] || flags="$flags -C relocation-model=static"
[ -n "${SAR_CROSS_RUSTFLAGS:-}" ] && flags="$flags $SAR_CROSS_RUSTFLAGS"
# RUSTFLAGS would override the per-target flags below and reach build scripts.
unset RUSTFLAGS CARGO_ENCODED_RUSTFLAGS CARGO_BUILD_RUSTFLAGS CARGO_BUILD_TARGET
export RUSTC=$RUSTC_BIN
export CARGO_TARGET_DIR=$OUT_DIR
export CARGO_TARGET_I686_UNKNOWN_LINUX_GNU_RUSTFLAGS=$flags
export CARGO_PROFILE_RELEASE_STRIP=symbols
jobs=()
[ -n "${SAR_CROSS_JOBS:-}" ] && jobs=(-j "$SAR_CROSS_JOBS")

say "rustflags: $flags"
say "target dir: $OUT_DIR"
t0=$(date +%s)
(cd "$ROOT" && "$CARGO_BIN" build --release --target "$TARGET" --bin sar-adapt "${jobs[@]}" "${extra[@]}") >&2
t1=$(date +%s)
say "cargo build took $((t1 - t0)) s"

[ -f "$BIN" ] || die "cargo finished but $BIN is missing"
# cargo's strip=symbols already stripped it; strip again in case a profile
# override switched that off (binutils' strip handles elf32-i386).
if command -v strip >/dev/null 2>&1; then strip "$BIN"; fi

desc=$(file -b "$BIN" 2>/dev/null || echo "?")
say "file: $desc"
case $desc in
    *"ELF 32-bit LSB"*"Intel 80386"*) ;;
    *) die "$BIN is not a 32-bit Intel 80386 ELF" ;;
esac
case $desc in
    *"statically linked"*|*"static-pie linked"*) ;;
    *) die "$BIN is not statically linked" ;;
esac
size=$(wc -c < "$BIN" | tr -d ' ')
say "size: $size bytes ($((size / 1024)) KiB)"
[ "$size" -lt "$MAX_SIZE" ] || die "binary is $size bytes, over the 8 MiB budget"
echo "$BIN"
