#!/bin/sh
# Copy the bundle to a robot and install it there, as nao, over ssh.
#
#   cross/deploy.sh [--bundle FILE] [--user NAME] [--restart] HOST [-- INSTALL ARGS]
#
#   HOST          the robot's address (its name or IP on your network)
#   --bundle FILE the tarball (default: the newest dist/sar-adapt-*-i686.tar.gz;
#                 make it with cross/build.sh && cross/bundle.sh)
#   --user NAME   ssh user (default nao)
#   --restart     after installing, restart the daemon and the shim: with
#                 `systemctl --user` when the robot has a user instance, else
#                 with ~/.local/opt/sar-adapt/bin/sar-adapt-launch.sh restart
#   INSTALL ARGS  passed to install.sh (default: none = user install under ~/.local)
#
# Example:
#   cross/build.sh && cross/bundle.sh && cross/deploy.sh --restart pepper.local
# ssh/scp ask for nao's password unless a key is installed (ssh-copy-id nao@HOST).
# Uses only sh, gzip and tar on the robot; the bundle is unpacked in
# ~/sar-adapt-bundle/ there and left for inspection.
set -eu

ROOT=$(cd "$(dirname "$0")/.." && pwd)
bundle=
user=nao
restart=0
host=

die() { printf 'deploy.sh: error: %s\n' "$*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case $1 in
        --bundle) shift; bundle=${1:?--bundle needs a file} ;;
        --bundle=*) bundle=${1#*=} ;;
        --user) shift; user=${1:?--user needs a name} ;;
        --user=*) user=${1#*=} ;;
        --restart) restart=1 ;;
        -h|--help) sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        --) shift; break ;;
        -*) die "unknown option '$1' (see --help)" ;;
        *) [ -z "$host" ] || die "one HOST only ('$host', then '$1')"; host=$1 ;;
    esac
    shift
done
[ -n "$host" ] || die "no HOST given (see --help)"

if [ -z "$bundle" ]; then
    bundle=$(ls -t "$ROOT"/dist/sar-adapt-*-i686.tar.gz 2>/dev/null | head -n 1 || true)
    [ -n "$bundle" ] || die "no bundle in $ROOT/dist: run cross/build.sh && cross/bundle.sh"
fi
[ -f "$bundle" ] || die "no bundle at $bundle"
name=$(basename "$bundle" .tar.gz)

# Quote the install.sh arguments for the remote shell.
args=
for a in "$@"; do
    args="$args '$(printf '%s' "$a" | sed "s/'/'\\\\''/g")'"
done

echo "deploy.sh: copying $bundle to $user@$host"
ssh "$user@$host" 'mkdir -p "$HOME/sar-adapt-bundle"'
scp "$bundle" "$user@$host:sar-adapt-bundle/$name.tar.gz"

echo "deploy.sh: installing on $host"
ssh "$user@$host" "set -e
cd \"\$HOME/sar-adapt-bundle\"
rm -rf '$name'
gzip -dc '$name.tar.gz' | tar -xf -
sh '$name/install.sh' $args"

if [ "$restart" = 1 ]; then
    echo "deploy.sh: restarting on $host"
    ssh "$user@$host" 'if systemctl --user show-environment >/dev/null 2>&1 && systemctl --user cat sar-adapt.service >/dev/null 2>&1; then
    systemctl --user restart sar-adapt.service sar-adapt-shim.service && systemctl --user --no-pager status sar-adapt.service | head -n 5
else
    "$HOME/.local/opt/sar-adapt/bin/sar-adapt-launch.sh" restart
fi'
fi
echo "deploy.sh: done"
