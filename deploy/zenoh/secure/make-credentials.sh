#!/usr/bin/env bash
# Makes the usrpwd credentials and session configs of a single-host secure
# deployment (what `dtp up --secure` does for each run, for peers started by
# hand).
#
#   deploy/zenoh/secure/make-credentials.sh [-o DIR] [-f PASSWORDS] [-t TEMPLATES]
#
# Writes to DIR (default deploy/zenoh/secure/credentials, mode 0700, every
# file 0600):
#   passwords.txt  user:password for planner, selector, controller, sim,
#                  observer, operator: random (128 bits), or those of -f
#                  PASSWORDS, a file of the same form (also what
#                  `dtp up --secure --credentials` takes);
#   PEER.dict      a peer's password dictionary: only the users that dial it;
#   NAME.json5     the config of each session: the template of TEMPLATES
#                  (default deploy/zenoh/secure/single-host) with its password
#                  and dictionary filled in. zenoh takes a password only
#                  inline, so these files are secret; start each peer with
#                  `dtp PEER --config DIR/PEER.json5`.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
out=deploy/zenoh/secure/credentials
from=""
templates=$here/single-host
while getopts "o:f:t:h" opt; do
    case $opt in
        o) out=$OPTARG ;;
        f) from=$OPTARG ;;
        t) templates=$OPTARG ;;
        *) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
    esac
done
users=(planner selector controller sim observer operator)
# Who dials whom (components/cli/src/up/secure.rs, User::accepts): each peer
# dials the ones before it in sim, controller, selector, planner; the
# observer dials every peer, the operator the planner (goals) and the sim
# (disturbances).
declare -A accepts=(
    [sim]="controller selector planner observer operator"
    [controller]="selector planner observer"
    [selector]="planner observer"
    [planner]="observer operator"
)

umask 077
mkdir -p "$out"
chmod 700 "$out"
dir=$(cd "$out" && pwd)
declare -A pw
if [[ -n $from ]]; then
    while IFS=: read -r u p; do
        [[ -z $u || $u == \#* ]] && continue
        pw[$u]=$p
    done < "$from"
else
    command -v openssl >/dev/null || { echo "make-credentials.sh: openssl not found" >&2; exit 1; }
    for u in "${users[@]}"; do pw[$u]=$(openssl rand -hex 16); done
fi
: > "$dir/passwords.txt"
for u in "${users[@]}"; do
    if [[ ! ${pw[$u]:-} =~ ^[A-Za-z0-9._~+-]+$ ]]; then
        echo "make-credentials.sh: no usable password for $u (letters, digits, ._~+- only)" >&2
        exit 2
    fi
    echo "$u:${pw[$u]}" >> "$dir/passwords.txt"
done
for u in "${users[@]}"; do
    if [[ -v accepts[$u] ]]; then
        : > "$dir/$u.dict"
        for a in ${accepts[$u]}; do echo "$a:${pw[$a]}" >> "$dir/$u.dict"; done
    fi
    sed -e "s|PASSWORD-FROM-make-credentials.sh|${pw[$u]}|" \
        -e "s|DICTIONARY-FROM-make-credentials.sh|$dir/$u.dict|" \
        -e "s|^// \(.*\)a TEMPLATE: [^;]*; |// \1written by make-credentials.sh (secret); |" \
        "$templates/$u.json5" > "$dir/$u.json5"
done
echo "wrote credentials and configs for ${users[*]} to $dir"
