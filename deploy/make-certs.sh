#!/usr/bin/env bash
# Make a private CA and certificates for slipmon over Zenoh TLS (mutual TLS).
# Usage: deploy/make-certs.sh OUT_DIR [CLIENT_CN ...]
#   OUT_DIR/ca.pem             the CA certificate every node trusts
#   OUT_DIR/slipmon.{key,pem}  the monitor daemon (CN=slipmon)
#   OUT_DIR/<cn>.{key,pem}     one per client (default: rover-stack)
#   CA_DIR/ca.key, ca.srl      the CA's private key and serial: NOT in OUT_DIR. CA_DIR is
#                              $SLIPMON_CA_DIR, default OUT_DIR with "-ca" appended. Keep it off
#                              the rover (run this script on a workstation and copy OUT_DIR over,
#                              or move CA_DIR away afterwards). An existing CA_DIR/ca.key is reused,
#                              so more clients can be added later with the same CA.
# Key permissions: every key 600; the daemon's key slipmon.key is made group-readable (640) by the
# group $SLIPMON_SERVICE_GROUP (default: slipmon, the systemd unit's Group=) when that group
# exists here (run as root on the rover after creating the user, see deploy/slipmon.service);
# otherwise the script says what to run on the rover.
# EC P-256 keys; certificates valid for 365 days for $SLIPMON_CERT_SAN
# (default DNS:localhost,IP:127.0.0.1; e.g. SLIPMON_CERT_SAN=DNS:rover,IP:10.0.0.2).
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [CLIENT_CN ...]}
shift
clients=("${@:-rover-stack}")
san=${SLIPMON_CERT_SAN:-DNS:localhost,IP:127.0.0.1}
group=${SLIPMON_SERVICE_GROUP:-slipmon}
out=${out%/}
ca_dir=${SLIPMON_CA_DIR:-${out}-ca}
ca_dir=${ca_dir%/}
mkdir -p "$out"
out=$(cd "$out" && pwd)
umask 077
mkdir -p "$ca_dir"
ca_dir=$(cd "$ca_dir" && pwd)
if [ "$ca_dir" = "$out" ]; then
  echo "make-certs.sh: SLIPMON_CA_DIR must not be OUT_DIR (the CA key must not go where the certificates go)" >&2
  exit 2
fi
chmod 700 "$ca_dir"
cd "$out"
if [ -f "$ca_dir/ca.key" ]; then
  [ -f ca.pem ] || openssl req -x509 -new -key "$ca_dir/ca.key" -out ca.pem -days 365 -subj "/CN=slipmon-ca" 2>/dev/null
else
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$ca_dir/ca.key" -out ca.pem \
    -days 365 -subj "/CN=slipmon-ca" 2>/dev/null
fi
for cn in slipmon "${clients[@]}"; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$cn.key" -out "$cn.csr" \
    -subj "/CN=$cn" 2>/dev/null
  printf "subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n" "$san" > "$cn.ext"
  openssl x509 -req -in "$cn.csr" -CA ca.pem -CAkey "$ca_dir/ca.key" -CAserial "$ca_dir/ca.srl" -CAcreateserial \
    -out "$cn.pem" -days 365 -extfile "$cn.ext" 2>/dev/null
  rm -f "$cn.csr" "$cn.ext"
  chmod 600 "$cn.key"
done
chmod 644 ./*.pem
chmod 755 "$out"
echo "certificates in $out: ca.pem slipmon.pem ${clients[*]/%/.pem}"
echo "CA private key in $ca_dir/ca.key: keep it off the rover"
if getent group "$group" >/dev/null 2>&1 && chgrp "$group" slipmon.key 2>/dev/null; then
  chmod 640 slipmon.key
  echo "slipmon.key: group $group may read it (640)"
else
  echo "slipmon.key: group $group not here (or not allowed); on the rover, as root:" \
    "chgrp $group <tls dir>/slipmon.key && chmod 640 <tls dir>/slipmon.key"
fi
