#!/usr/bin/env bash
# Makes the certificates of one run's hosts: a certificate authority of the run's own, the
# learner's host's certificate (valid for the addresses remote hosts connect to), and one
# certificate per remote host (its name is its identity: `deploy/actors.sh --host NAME`):
#
#   deploy/certs.sh --out DIR --learner ADDRESS[,ADDRESS...] --host NAME [--host NAME ...] [--days N]
#
# e.g. deploy/certs.sh --out certs/run1 --learner 10.0.0.1,learner.lan --host gpu-box --host laptop
# writes DIR/ca.pem (give it to every host), DIR/learner.{pem,key} (the learner's host's, for
# `launch.sh --listen tls/... --certs DIR`), DIR/NAME.{pem,key} (host NAME's, for
# `actors.sh --certs DIR`). Each host needs ca.pem and its own pair only; DIR/ca.key signs new
# hosts in (run again with the same --out: existing files are kept) and stays with you.
# EC P-256 keys; every certificate may serve and connect (mutual TLS).
set -eo pipefail
out="" learner="" hosts=() days=365
while [[ $# -gt 0 ]]; do
    case "$1" in
        --out) out="$2"; shift 2 ;;
        --learner) learner="$2"; shift 2 ;;
        --host) hosts+=("$2"); shift 2 ;;
        --days) days="$2"; shift 2 ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "certs.sh: unknown argument '$1' (allowed: --out DIR, --learner ADDRESS[,ADDRESS...], --host NAME, --days N)" >&2; exit 2 ;;
    esac
done
[[ -n "$out" ]] || { echo "certs.sh: --out DIR is required" >&2; exit 2; }
[[ -n "$learner" ]] || { echo "certs.sh: --learner ADDRESS[,ADDRESS...] is required: the addresses (IP or DNS name) remote hosts connect to" >&2; exit 2; }
[[ "$days" =~ ^[1-9][0-9]*$ ]] || { echo "certs.sh: --days '$days' is not a positive whole number" >&2; exit 2; }
for name in "${hosts[@]}" learner; do
    [[ "$name" =~ ^[A-Za-z0-9._-]{1,128}$ ]] || { echo "certs.sh: host name '$name' must be 1 to 128 letters, digits, '-', '_' or '.'" >&2; exit 2; }
done
command -v openssl >/dev/null || { echo "certs.sh: openssl is needed (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$out"
umask 077

if [[ ! -f "$out/ca.pem" ]]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$out/ca.key" -out "$out/ca.pem" \
        -days "$days" -subj "/CN=cocrit run CA" -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

# sign NAME SUBJECT_ALT_NAMES
sign() {
    local name="$1" san="$2"
    [[ -f "$out/$name.pem" ]] && { echo "certs.sh: keeping $out/$name.pem"; return 0; }
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$out/$name.key" -out "$out/$name.csr" -subj "/CN=$name" 2>/dev/null
    openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial -out "$out/$name.pem" -days "$days" \
        -extfile <(printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyAgreement\n' "$san") 2>/dev/null
    rm -f "$out/$name.csr"
    echo "certs.sh: wrote $out/$name.pem and $out/$name.key"
}

sans=()
IFS=',' read -ra addresses <<<"$learner"
for a in "${addresses[@]}"; do
    if [[ "$a" =~ ^[0-9.]+$ || "$a" == *:* ]]; then sans+=("IP:$a"); else sans+=("DNS:$a"); fi
done
sign learner "$(IFS=,; echo "${sans[*]}")"
for name in "${hosts[@]}"; do
    sign "$name" "DNS:$name"
done
chmod 644 "$out"/*.pem
