#!/usr/bin/env bash
# Make a private CA and certificates for a harvest deployment (mutual TLS between routers and services).
# usage: deploy/certs/make-certs.sh OUT_DIR [router-host] [client-cn ...]
# The router certificate carries the host as a subject alternative name (DNS and IP); each client
# certificate's common name is the subject the router's access control matches (cert_common_names).
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [router-host] [client-cn ...]}
host=${2:-localhost}
shift $(( $# >= 2 ? 2 : 1 ))
clients=("$@")
[ ${#clients[@]} -gt 0 ] || clients=(perception localiser arm sim viewer)
mkdir -p "$out"
cd "$out"
days=825
openssl req -x509 -newkey rsa:2048 -nodes -days $days -subj "/CN=harvest-ca" -keyout ca-key.pem -out ca.pem 2>/dev/null
san="subjectAltName=DNS:$host,DNS:localhost,IP:127.0.0.1"
openssl req -newkey rsa:2048 -nodes -subj "/CN=$host" -keyout router-key.pem -out router.csr 2>/dev/null
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days $days \
  -extfile <(printf '%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' "$san") \
  -out router.pem 2>/dev/null
for cn in "${clients[@]}"; do
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$cn" -keyout "$cn-key.pem" -out "$cn.csr" 2>/dev/null
  openssl x509 -req -in "$cn.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days $days \
    -extfile <(printf '%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=clientAuth,serverAuth\n' "$san") \
    -out "$cn.pem" 2>/dev/null
done
rm -f ./*.csr ./*.srl
echo "certificates in $out: ca.pem, router.pem, ${clients[*]/%/.pem}"
