#!/usr/bin/env bash
# Make a private CA and a router certificate for the base station, with openssl.
#
#   deploy/make-certs.sh OUT_DIR NAME_OR_IP [NAME_OR_IP ...]
#   deploy/make-certs.sh --clients OUT_DIR USER [USER ...]
#
# The second form signs a client certificate per user (CN = the user, e.g. coordinator,
# agent-r1, bridge-r1) with OUT_DIR's CA, for `distrecon deploy --mtls OUT_DIR/clients`: it
# writes OUT_DIR/clients/<user>.pem and <user>.key.
#
# writes OUT_DIR/ca.pem, OUT_DIR/ca.key (keep it offline), OUT_DIR/router.pem and
# OUT_DIR/router.key. Every name or address the robots use to reach the base station must be
# listed: the clients check the router's certificate against it (e.g. 192.168.1.10 base.lab).
# Then: distrecon deploy WORLD --router tls/<address>:7447 --tls-ca OUT_DIR/ca.pem
#       --tls-cert OUT_DIR/router.pem --tls-key OUT_DIR/router.key --out DIR
set -euo pipefail
if [ "${1:-}" = "--clients" ]; then
    [ $# -ge 3 ] || { echo "usage: $0 --clients OUT_DIR USER [USER ...]" >&2; exit 2; }
    out=$2
    shift 2
    [ -f "$out/ca.pem" ] && [ -f "$out/ca.key" ] || { echo "$0: no CA in $out (make it first)" >&2; exit 2; }
    mkdir -p "$out/clients"
    days=${DAYS:-825}
    for user in "$@"; do
        openssl req -newkey rsa:3072 -nodes -sha256 -subj "/CN=$user" -keyout "$out/clients/$user.key" \
            -out "$out/clients/$user.csr" 2>/dev/null
        printf "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=clientAuth\n" \
            > "$out/clients/$user.ext"
        openssl x509 -req -in "$out/clients/$user.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
            -days "$days" -sha256 -extfile "$out/clients/$user.ext" -out "$out/clients/$user.pem" 2>/dev/null
        rm -f "$out/clients/$user.csr" "$out/clients/$user.ext"
        chmod 600 "$out/clients/$user.key"
    done
    rm -f "$out/ca.srl"
    echo "client certificates for $* in $out/clients"
    exit 0
fi
if [ $# -lt 2 ]; then
    echo "usage: $0 OUT_DIR NAME_OR_IP [NAME_OR_IP ...]" >&2
    exit 2
fi
out=$1
shift
mkdir -p "$out"
san=""
for host in "$@"; do
    if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san+="IP:$host,"; else san+="DNS:$host,"; fi
done
san=${san%,}
days=${DAYS:-825}
openssl req -x509 -newkey rsa:3072 -nodes -sha256 -days "$days" -subj "/CN=distrecon CA" \
    -keyout "$out/ca.key" -out "$out/ca.pem" 2>/dev/null
openssl req -newkey rsa:3072 -nodes -sha256 -subj "/CN=$1" -keyout "$out/router.key" -out "$out/router.csr" 2>/dev/null
printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n" \
    "$san" > "$out/router.ext"
openssl x509 -req -in "$out/router.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial -days "$days" \
    -sha256 -extfile "$out/router.ext" -out "$out/router.pem" 2>/dev/null
rm -f "$out/router.csr" "$out/router.ext" "$out/ca.srl"
chmod 600 "$out/ca.key" "$out/router.key"
echo "CA $out/ca.pem, router certificate $out/router.pem for $san"
