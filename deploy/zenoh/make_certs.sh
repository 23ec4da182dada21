#!/usr/bin/env bash
# Make a farm CA and mTLS certificates for the zenoh router, robots and the ground station.
#   deploy/zenoh/make_certs.sh OUTDIR ROUTER_HOST [ROBOT ...]
# e.g. deploy/zenoh/make_certs.sh /etc/ugv-stack/zenoh router.farm.lan ugv1 ugv2
# Writes ca.pem (+ ca-key.pem: keep it OFFLINE), router-{cert,key}.pem (SAN = ROUTER_HOST,
# localhost, 127.0.0.1), ground-{cert,key}.pem (CN ground-station) and <robot>-{cert,key}.pem
# (CN <robot>). The router's access control matches these CNs (deploy/zenoh/router.json5).
set -euo pipefail
out=${1:?usage: make_certs.sh OUTDIR ROUTER_HOST [ROBOT ...]}
host=${2:?usage: make_certs.sh OUTDIR ROUTER_HOST [ROBOT ...]}
shift 2
robots=("${@:-ugv1}")
mkdir -p "$out"
umask 077
cd "$out"
new_key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
if [[ ! -f ca.pem ]]; then
  new_key ca-key.pem
  openssl req -x509 -new -key ca-key.pem -days 3650 -subj "/CN=ugv-stack farm CA" -out ca.pem
fi
issue() { # file-stem common-name subjectAltName
  new_key "$1-key.pem"
  openssl req -new -key "$1-key.pem" -subj "/CN=$2" -out "$1.csr"
  printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$3" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 825 \
    -extfile "$1.ext" -out "$1-cert.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
issue router router "DNS:$host,DNS:localhost,IP:127.0.0.1"
issue ground ground-station "DNS:ground-station"
for r in "${robots[@]}"; do issue "$r" "$r" "DNS:$r"; done
chmod 600 ./*-key.pem
chmod 644 ca.pem ./*-cert.pem
echo "wrote $(ls "$out" | tr '\n' ' ')"
