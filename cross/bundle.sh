#!/bin/sh
# Make the robot bundle dist/sar-adapt-<version>-i686.tar.gz:
#
#   sar-adapt-<version>-i686/
#     install.sh            cross/install.sh (run it on the robot)
#     bin/sar-adapt         the i686 binary (cross/build.sh), or $SAR_ADAPT_BINARY
#     bin/sar-adapt-launch.sh   systemd/autoload/sar-adapt-launch.sh
#     assets/...            everything under assets/ (Q-tables, user models,
#                           personalities, recipes, config, shim)
#     systemd/...           the units (system, user/, autoload/)
#     doc/README.md         the crate's README, when there is one
#     doc/LICENSE, doc/CITATION.cff
#     share/man/man1/       sar-adapt.1 and a page per subcommand (sar-adapt man)
#     share/completions/    bash, zsh and fish completions (sar-adapt completions)
#     VERSION, SHA256SUMS
#
#   cross/bundle.sh [--out-dir DIR]
# Environment: SAR_ADAPT_BINARY (binary to ship), SAR_ADAPT_ASSETS (assets dir,
# default <repo>/assets), SAR_ADAPT_DIST_DIR (same as --out-dir; default <repo>/dist).
# The last line on stdout is the path of the tarball.
set -eu

ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${SAR_ADAPT_DIST_DIR:-$ROOT/dist}
ASSETS=${SAR_ADAPT_ASSETS:-$ROOT/assets}

say() { printf 'bundle.sh: %s\n' "$*" >&2; }
die() { printf 'bundle.sh: error: %s\n' "$*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case $1 in
        --out-dir) shift; OUT=${1:?--out-dir needs a directory} ;;
        --out-dir=*) OUT=${1#*=} ;;
        -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done

# version = "..." of [package] (the first version line of Cargo.toml).
VERSION=$(sed -n '/^\[package\]/,/^\[/s/^version *= *"\([^"]*\)".*/\1/p' "$ROOT/Cargo.toml" | head -n 1)
[ -n "$VERSION" ] || die "no version found in $ROOT/Cargo.toml"

BIN=${SAR_ADAPT_BINARY:-$("$ROOT/cross/build.sh" --print-path)}
[ -f "$BIN" ] || die "no binary at $BIN: run cross/build.sh first (or set SAR_ADAPT_BINARY)"
case $(file -b "$BIN" 2>/dev/null || echo unknown) in
    *"Intel 80386"*) ;;
    *) say "note: $BIN is not an i686 binary; the bundle is still named i686" ;;
esac
[ -d "$ASSETS" ] || die "no assets directory at $ASSETS"

NAME=sar-adapt-$VERSION-i686
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
STAGE=$(mktemp -d "${TMPDIR:-/tmp}/sar-adapt-bundle.XXXXXX")
trap 'rm -rf "$STAGE"' EXIT INT TERM
D=$STAGE/$NAME
mkdir -p "$D/bin" "$D/assets" "$D/systemd" "$D/doc"

cp "$BIN" "$D/bin/sar-adapt"
chmod 755 "$D/bin/sar-adapt"
cp "$ROOT/systemd/autoload/sar-adapt-launch.sh" "$D/bin/sar-adapt-launch.sh"
chmod 755 "$D/bin/sar-adapt-launch.sh"
cp "$ROOT/cross/install.sh" "$D/install.sh"
chmod 755 "$D/install.sh"
cp -R "$ASSETS/." "$D/assets/"
cp -R "$ROOT/systemd/." "$D/systemd/"
[ -f "$ROOT/README.md" ] && cp "$ROOT/README.md" "$D/doc/README.md"
for f in LICENSE CITATION.cff; do
    [ -f "$ROOT/$f" ] && cp "$ROOT/$f" "$D/doc/$f"
done
# Man pages and completions, generated from the CLI definition by the
# shipped binary (an i686 binary runs on an x86_64 Linux host) or, where it
# cannot run, by the host build of the same source.
GEN=
for b in "$BIN" "$ROOT/target/release/sar-adapt"; do
    if [ -x "$b" ] && "$b" --version >/dev/null 2>&1; then GEN=$b; break; fi
done
[ -n "$GEN" ] || die "cannot run $BIN to generate the man pages and completions (build the host binary: cargo build --release)"
mkdir -p "$D/share/man/man1" "$D/share/completions"
"$GEN" man --out-dir "$D/share/man/man1"
"$GEN" completions bash > "$D/share/completions/sar-adapt.bash"
"$GEN" completions zsh > "$D/share/completions/_sar-adapt"
"$GEN" completions fish > "$D/share/completions/sar-adapt.fish"
echo "$VERSION" > "$D/VERSION"
# Drop editor and build droppings that may sit in assets/.
find "$D" \( -name '*~' -o -name '*.tmp' -o -name '.#*' -o -name '__pycache__' -o -name '*.pyc' \) -prune -exec rm -rf {} + 2>/dev/null || true
(cd "$D" && find . -type f ! -name SHA256SUMS | sort | sed 's#^\./##' | while IFS= read -r f; do sha256sum "$f"; done) > "$STAGE/SHA256SUMS"
mv "$STAGE/SHA256SUMS" "$D/SHA256SUMS"

TARBALL=$OUT/$NAME.tar.gz
# GNU tar: stable order and owner; fall back to plain tar elsewhere.
if tar --version 2>/dev/null | grep -q 'GNU tar'; then
    (cd "$STAGE" && tar --sort=name --owner=0 --group=0 --numeric-owner -cf - "$NAME") | gzip -n > "$TARBALL.tmp"
else
    (cd "$STAGE" && tar -cf - "$NAME") | gzip > "$TARBALL.tmp"
fi
mv -f "$TARBALL.tmp" "$TARBALL"
size=$(wc -c < "$TARBALL" | tr -d ' ')
say "$(cd "$D" && find . -type f | wc -l | tr -d ' ') files, $size bytes"
echo "$TARBALL"
