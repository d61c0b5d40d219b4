#!/usr/bin/env bash
# Make a private CA and certificates for slipmon over Zenoh TLS (mutual TLS).
# Usage: deploy/make-certs.sh OUT_DIR [CLIENT_CN ...]
#   OUT_DIR/ca.pem            the CA every node trusts
#   OUT_DIR/slipmon.{key,pem} the monitor daemon (CN=slipmon)
#   OUT_DIR/<cn>.{key,pem}    one per client (default: rover-stack)
# EC P-256 keys; certificates valid for 365 days for localhost / 127.0.0.1 (edit SAN for real hosts).
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [CLIENT_CN ...]}
shift
clients=("${@:-rover-stack}")
san=${SLIPMON_CERT_SAN:-DNS:localhost,IP:127.0.0.1}
mkdir -p "$out"
cd "$out"
umask 077
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout ca.key -out ca.pem \
  -days 365 -subj "/CN=slipmon-ca" 2>/dev/null
for cn in slipmon "${clients[@]}"; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$cn.key" -out "$cn.csr" \
    -subj "/CN=$cn" 2>/dev/null
  printf "subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n" "$san" > "$cn.ext"
  openssl x509 -req -in "$cn.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$cn.pem" -days 365 \
    -extfile "$cn.ext" 2>/dev/null
  rm -f "$cn.csr" "$cn.ext"
done
chmod 644 ca.pem ./*.pem
echo "certificates in $out: ca.pem slipmon.pem ${clients[*]/%/.pem}"
