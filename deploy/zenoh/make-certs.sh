#!/bin/sh
# A private CA and one certificate per identity, for Zenoh TLS with mutual authentication (mTLS).
# usage: make-certs.sh [--robots N] DIR HOST_OR_IP NAME...   e.g. make-certs.sh tls 10.0.0.5 router sim planner
# The first NAME is the router (its certificate names HOST_OR_IP); the others are services, each its own
# certificate whose common name (CN) is the subject that access_control's cert_common_names matches.
# --robots N adds robot0 .. robot<N-1>, one identity per robot, as `rlnav acl --robots N` names them.
set -eu
robots=0
if [ "${1:-}" = --robots ]; then
  robots=${2:-}
  case $robots in ''|*[!0-9]*) robots=0 ;; esac
  if [ "$robots" -lt 1 ]; then
    echo "make-certs.sh: --robots must be an integer of 1 or more, not '${2:-}'" >&2; exit 2
  fi
  shift 2
fi
if [ $# -lt 2 ]; then
  echo "usage: make-certs.sh [--robots N] DIR HOST_OR_IP NAME..." >&2; exit 2
fi
dir=$1; host=$2; shift 2
k=0
while [ "$k" -lt "$robots" ]; do set -- "$@" "robot$k"; k=$((k + 1)); done
mkdir -p "$dir"; cd "$dir"
umask 077
if [ ! -f ca.pem ]; then
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out ca-key.pem
  openssl req -x509 -new -key ca-key.pem -sha256 -days 825 -subj "/CN=rlnav-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.pem
fi
case $host in *[!0-9.]*) san="DNS:$host,DNS:localhost,IP:127.0.0.1" ;; *) san="IP:$host,DNS:localhost,IP:127.0.0.1" ;; esac
for name in "$@"; do
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$name-key.pem"
  openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$name.csr"
  printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' \
    "$san" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 -sha256 \
    -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
done
chmod 644 ca.pem ./*.pem 2>/dev/null || true
chmod 600 ./*-key.pem
