#!/bin/sh
# Fetch new session records from a robot into a local directory, incrementally.
#
#   cross/fetch-sessions.sh [--user NAME] [--remote-dir DIR] HOST DEST
#   cross/fetch-sessions.sh --local ROBOT_DIR DEST
#
#   HOST            the robot's address (over ssh, as nao by default)
#   DEST            local directory (created 0700); run it again to fetch only
#                   what is new
#   --user NAME     ssh user (default nao)
#   --remote-dir D  the robot's sessions directory (default: the user
#                   install's ~/.local/state/sar-adapt/sessions; a system
#                   install keeps them in /var/lib/sar-adapt/sessions)
#   --local DIR     read DIR on this machine instead of a robot (a copy of a
#                   robot's directory, a mounted card)
#
# A file is fetched when DEST lacks it or holds fewer bytes (session files
# are only ever appended to, so a session still being played is fetched
# again next time). Each file lands whole (a temporary file, then a rename);
# nothing is ever deleted, here or on the robot. Needs only sh, wc and cat
# on the robot (no rsync, which NAOqi's system lacks).
# Then: sar-adapt sessions export DEST --out csv/ ; sar-adapt report DEST --out report/
set -eu

user=nao
remote_dir='.local/state/sar-adapt/sessions'
local_src=
host=
dest=

die() { printf 'fetch-sessions.sh: error: %s\n' "$*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case $1 in
        --user) shift; user=${1:?--user needs a name} ;;
        --remote-dir) shift; remote_dir=${1:?--remote-dir needs a directory} ;;
        --local) shift; local_src=${1:?--local needs a directory} ;;
        -h|--help) sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) die "unknown option '$1' (see --help)" ;;
        *)
            if [ -z "$local_src" ] && [ -z "$host" ]; then host=$1
            elif [ -z "$dest" ]; then dest=$1
            else die "too many arguments ('$1')"; fi ;;
    esac
    shift
done
[ -n "$dest" ] || die "no DEST directory (see --help)"
[ -n "$local_src" ] || [ -n "$host" ] || die "no HOST (or --local DIR) to fetch from"
case $remote_dir in *"'"*) die "--remote-dir must not contain a quote" ;; esac

case $local_src in *"'"*) die "--local must not contain a quote" ;; esac

# The listing of DIR: "SIZE NAME" per session file.
list() {
    printf "cd '%s' 2>/dev/null || exit 3\n" "$1"
    printf '%s\n' 'for f in *.jsonl; do [ -f "$f" ] && printf "%s %s\n" "$(wc -c < "$f" | tr -d " ")" "$f"; done; exit 0'
}

remote() { # remote SHELL-TEXT
    if [ -n "$local_src" ]; then
        sh -c "$1"
    else
        ssh "$user@$host" "$1"
    fi
}

[ -z "$local_src" ] || [ -d "$local_src" ] || die "$local_src is not a directory"
mkdir -p "$dest"
chmod 700 "$dest"
listing=$(remote "$(list "${local_src:-$remote_dir}")") || {
    rc=$?
    [ $rc -eq 3 ] && die "no sessions directory $remote_dir on ${host:-$local_src} (set --remote-dir)"
    die "cannot list the sessions (exit $rc)"
}

new=0 grown=0 same=0
printf '%s\n' "$listing" | {
    while read -r size name; do
        [ -n "$name" ] || continue
        case $name in
            *[!A-Za-z0-9._-]*|.*) printf 'fetch-sessions.sh: skipped odd name %s\n' "$name" >&2; continue ;;
        esac
        have=-1
        [ -f "$dest/$name" ] && have=$(wc -c < "$dest/$name" | tr -d ' ')
        if [ "$have" -ge "$size" ]; then same=$((same + 1)); continue; fi
        tmp="$dest/.$name.part"
        if [ -n "$local_src" ]; then
            cat "$local_src/$name" > "$tmp"
        else
            ssh "$user@$host" "cat '$remote_dir/$name'" > "$tmp"
        fi
        chmod 600 "$tmp"
        mv -f "$tmp" "$dest/$name"
        if [ "$have" -lt 0 ]; then new=$((new + 1)); else grown=$((grown + 1)); fi
    done
    printf 'fetched %d new and %d grown session files into %s (%d already there)\n' "$new" "$grown" "$dest" "$same"
}
