#!/bin/sh
# Make a private CA and a router certificate for the TLS option of the secure router.
#   sh deploy/secure/gen_tls.sh OUT_DIR ROUTER_HOSTNAME [ROUTER_IP]
# Writes OUT_DIR/ca.pem (give it to every client), OUT_DIR/router.pem and
# OUT_DIR/router.key (router host only; keep the key private). See docs/SECURITY.md.
set -eu
out=${1:?usage: gen_tls.sh OUT_DIR ROUTER_HOSTNAME [ROUTER_IP]}
host=${2:?usage: gen_tls.sh OUT_DIR ROUTER_HOSTNAME [ROUTER_IP]}
ip=${3:-127.0.0.1}
mkdir -p "$out"
umask 077
openssl req -x509 -newkey rsa:3072 -nodes -keyout "$out/ca.key" -out "$out/ca.pem" \
  -days 825 -subj "/CN=amber-ca" 2>/dev/null
openssl req -newkey rsa:3072 -nodes -keyout "$out/router.key" -out "$out/router.csr" \
  -subj "/CN=$host" 2>/dev/null
printf 'subjectAltName=DNS:%s,IP:%s\n' "$host" "$ip" > "$out/router.ext"
openssl x509 -req -in "$out/router.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
  -CAcreateserial -out "$out/router.pem" -days 825 -extfile "$out/router.ext" 2>/dev/null
rm -f "$out/router.csr" "$out/router.ext"
echo "wrote $out/ca.pem $out/router.pem $out/router.key (keep ca.key offline)"
