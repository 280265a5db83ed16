#!/usr/bin/env bash
# Makes a certificate authority and one certificate per dtp session for zenoh
# mTLS (deploy/zenoh/secure/multi-host/), with openssl (tested with 3.0).
#
#   deploy/certs/make-certs.sh [-o DIR] [-d DAYS] [NAME=ADDR[,ADDR…] …]
#
# Every certificate's common name is its user's name (planner, selector,
# controller, sim, observer, operator): the peers' access control takes it
# as the subject. Its subjectAltNames are the addresses its owner listens on
# (zenoh checks them when it dials: verify_name_on_connect). Defaults: the
# two-host example of deploy/README.md, planner=10.0.0.1 and the other peers
# 10.0.0.2; observer and operator only dial, so they need no address. A
# NAME=ADDR argument replaces a default address or adds a name; ADDR is an
# IP address or a DNS name.
#
# Writes to DIR (default deploy/certs/out, mode 0700): ca.pem (give it to
# every host), ca.key (keep it offline; it signs new certificates), and
# NAME.pem / NAME.key for each name (a key only to the host that runs it).
# Keys are mode 0600. An existing CA in DIR is reused, so more certificates
# can be added later; delete DIR to start over.
set -euo pipefail

out=deploy/certs/out
days=825
while getopts "o:d:h" opt; do
    case $opt in
        o) out=$OPTARG ;;
        d) days=$OPTARG ;;
        *) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
    esac
done
shift $((OPTIND - 1))

declare -A addr=(
    [planner]=10.0.0.1 [selector]=10.0.0.2 [controller]=10.0.0.2 [sim]=10.0.0.2
    [observer]= [operator]=
)
order=(planner selector controller sim observer operator)
for a in "$@"; do
    case $a in
        *=*) name=${a%%=*} ;;
        *) echo "make-certs.sh: expected NAME=ADDR, got '$a'" >&2; exit 2 ;;
    esac
    if [[ ! $name =~ ^[A-Za-z0-9_.-]+$ ]]; then
        echo "make-certs.sh: bad name '$name'" >&2; exit 2
    fi
    [[ -v addr[$name] ]] || order+=("$name")
    addr[$name]=${a#*=}
done

command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }
umask 077
mkdir -p "$out"
chmod 700 "$out"

if [[ ! -f $out/ca.key ]]; then
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/ca.key" -out "$out/ca.pem" -days "$days" -subj "/CN=dtp CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
    echo "made CA $out/ca.pem"
fi

for name in "${order[@]}"; do
    san=""
    IFS=, read -ra list <<< "${addr[$name]}"
    for a in "${list[@]}"; do
        [[ -z $a ]] && continue
        if [[ $a =~ ^[0-9.]+$ || $a == *:* ]]; then san+="IP:$a,"; else san+="DNS:$a,"; fi
    done
    ext="$out/$name.ext"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=serverAuth,clientAuth"
        [[ -n $san ]] && echo "subjectAltName=${san%,}"
    } > "$ext"
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$out/$name.key" -out "$out/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -days "$days" -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
    rm -f "$out/$name.csr" "$ext"
    chmod 600 "$out/$name.key"
    chmod 644 "$out/$name.pem"
    echo "made $out/$name.pem (CN=$name${san:+, ${san%,}})"
done
chmod 644 "$out/ca.pem"
