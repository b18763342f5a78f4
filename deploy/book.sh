#!/usr/bin/env bash
# Builds the book (docs/, an mdBook) into target/book/; open target/book/index.html. Installs
# mdbook at the pinned version into the project's .venv/bin first when it is missing (cargo
# install, no default features: a few minutes, once). deploy/test.sh runs it.
set -eo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
version="0.5.4"
mdbook="$root/.venv/bin/mdbook"
if [[ "$("$mdbook" --version 2>/dev/null)" != "mdbook v$version" ]]; then
    echo "book: installing mdbook $version into $root/.venv (cargo install, a few minutes once)" >&2
    cargo install mdbook --version "$version" --locked --no-default-features --quiet --root "$root/.venv"
fi
exec "$mdbook" build "$root/docs"
