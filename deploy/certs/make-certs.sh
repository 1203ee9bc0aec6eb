#!/usr/bin/env bash
# Make (or extend) a private CA and the certificates of a harvest deployment (mutual TLS between routers and
# services).
#
# usage: deploy/certs/make-certs.sh OUT_DIR [router-host] [client-cn ...]
#
# - The CA is made once: an existing OUT_DIR/ca.pem with its key is kept, so running the script again with a
#   new client name adds that client (existing certificates are kept too; delete one to reissue it).
# - The CA key lives apart, in OUT_DIR/ca-private/ (mode 700): copy only ca.pem and a host's own certificate
#   and key to that host, never ca-private/.
# - The router certificate carries the host as a subject alternative name (DNS and IP) and the extended key
#   usage serverAuth (and clientAuth, for a router that connects to a peer router). A client certificate has
#   clientAuth only and no host name: it cannot serve as a router (TLS clients refuse it), so a viewer
#   laptop's certificate cannot impersonate the router. Each client's common name is the subject the router's
#   access control matches (cert_common_names).
# Environment: HARVEST_CERT_DAYS (default 825), HARVEST_CA_DIR (default OUT_DIR/ca-private).
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [router-host] [client-cn ...]}
host=${2:-localhost}
shift $(( $# >= 2 ? 2 : 1 ))
clients=("$@")
[ ${#clients[@]} -gt 0 ] || clients=(perception localiser arm sim harvester viewer)
days=${HARVEST_CERT_DAYS:-825}
mkdir -p "$out"
out=$(cd "$out" && pwd)
ca_dir=${HARVEST_CA_DIR:-$out/ca-private}
umask 077
mkdir -p "$ca_dir"
chmod 700 "$ca_dir"
ca_key="$ca_dir/ca-key.pem"
cd "$out"
for cn in "${clients[@]}"; do
  case "$cn" in
    router|ca|ca-private|*/*|"") echo "make-certs: '$cn' is not a usable client name" >&2; exit 2 ;;
  esac
done

if [ -f ca.pem ] && [ -f "$ca_key" ]; then
  echo "keeping the CA in $out/ca.pem"
elif [ -f ca.pem ] || [ -f "$ca_key" ]; then
  echo "make-certs: found ca.pem or $ca_key but not both; refusing to make a new CA over half of one" >&2
  exit 2
else
  openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -subj "/CN=harvest-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -keyout "$ca_key" -out ca.pem 2>/dev/null
  echo "made a new CA: $out/ca.pem (key in $ca_key)"
fi

issue() {  # issue CN EXTENSIONS: a key and a certificate signed by the CA, unless they exist already
  local cn=$1 ext=$2 file=$3
  if [ -f "$file.pem" ] && [ -f "$file-key.pem" ]; then
    echo "keeping $file.pem"
    return
  fi
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$cn" -keyout "$file-key.pem" -out "$file.csr" 2>/dev/null
  openssl x509 -req -in "$file.csr" -CA ca.pem -CAkey "$ca_key" -CAserial "$ca_dir/ca.srl" -CAcreateserial \
    -days "$days" -extfile <(printf '%s\n' "$ext") -out "$file.pem" 2>/dev/null
  rm -f "$file.csr"
  echo "issued $file.pem (CN=$cn)"
}

base="basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment"
if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san="IP:$host,DNS:localhost,IP:127.0.0.1"; else san="DNS:$host,DNS:localhost,IP:127.0.0.1"; fi
issue "$host" "$base
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$san" router
for cn in "${clients[@]}"; do
  issue "$cn" "$base
extendedKeyUsage=clientAuth" "$cn"
done
chmod 644 ca.pem ./*.pem 2>/dev/null || true
chmod 600 ./*-key.pem
echo "certificates in $out: ca.pem, router.pem, ${clients[*]/%/.pem}; CA key in $ca_key (keep it off the hosts)"
