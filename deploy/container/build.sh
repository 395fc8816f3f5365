#!/usr/bin/env bash
# Builds the images of docker-compose.yml on a Docker host that reaches no image registry
# (PyPI and Debian's apt reachable; docs/deploy.md): idempotent, prints what each step took.
#   1. lasp-base:bookworm  a Debian bookworm minbase with python3 (mmdebstrap, docker import)
#   2. prom/prometheus:... the compose file's Prometheus image, made from Debian's prometheus
#   3. .cache/wheelhouse   every runtime wheel ([project].dependencies, CPU torch; no dev extra)
#   4. lasp-stream:latest  the Dockerfile, FROM the local base, pip offline from the wheelhouse
# Steps 1 and 2 are skipped when the image exists, 3 when the wheelhouse matches pyproject.toml.
# Needs root (mmdebstrap), docker, mmdebstrap and python3 (pip). The classic builder is used
# (DOCKER_BUILDKIT=0): BuildKit would pull its frontend from a registry.
#   LASP_TORCH_WHEEL  a local torch==2.13.0 CPU wheel (default: the one in /opt/wheels, if any;
#                     otherwise it is downloaded from LASP_TORCH_INDEX)
#   LASP_DEBIAN_MIRROR  the Debian mirror for mmdebstrap (default deb.debian.org)
#   LASP_REBUILD_BASE=1  rebuild the base and Prometheus images even when present
set -euo pipefail
cd "$(dirname "$0")/../.."

BASE_IMAGE=${LASP_BASE_IMAGE:-lasp-base:bookworm}
# The Prometheus image is the one docker-compose.yml names, so `up` finds it locally.
PROM_IMAGE=$(sed -n 's/^ *image: *\(prom\/prometheus:[^ ]*\) *$/\1/p' docker-compose.yml | head -n 1)
PROJECT_IMAGE=$(sed -n 's/^ *image: *\(lasp-stream:[^ ]*\) *$/\1/p' docker-compose.yml | head -n 1)
MIRROR=${LASP_DEBIAN_MIRROR:-http://deb.debian.org/debian}
TORCH_INDEX=${LASP_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
TORCH_WHEEL=${LASP_TORCH_WHEEL:-$(ls /opt/wheels/torch-2.13.0+cpu-cp311-*.whl 2>/dev/null | head -n 1 || true)}
WHEELHOUSE=.cache/wheelhouse
IMPORT_PATH="ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
[ -n "$PROM_IMAGE" ] && [ -n "$PROJECT_IMAGE" ] || { echo "build: no image names in docker-compose.yml" >&2; exit 1; }

t_start=$(date +%s)
step_start=0
step() { step_start=$(date +%s); echo "build: $*"; }
done_step() { echo "build:   done in $(( $(date +%s) - step_start )) s${1:+ ($1)}"; }
have_image() { [ "${LASP_REBUILD_BASE:-0}" != 1 ] && docker image inspect "$1" >/dev/null 2>&1; }

tmp=$(mktemp -d)
server_pid=
cleanup() {
    if [ -n "$server_pid" ]; then kill "$server_pid" 2>/dev/null || true; fi
    rm -rf "$tmp"
}
trap cleanup EXIT

# A rootfs tarball of Debian bookworm (minbase plus the given packages) imported as an image.
debian_image() {
    local tag=$1 include=$2; shift 2
    mmdebstrap --quiet --variant=minbase --include="$include" \
        --customize-hook='rm -rf "$1"/var/cache/apt/archives/*.deb "$1"/var/lib/apt/lists/*' \
        bookworm "$tmp/rootfs.tar" "$MIRROR" >"$tmp/mmdebstrap.log" 2>&1 \
        || { tail -n 30 "$tmp/mmdebstrap.log" >&2; echo "build: mmdebstrap failed" >&2; exit 1; }
    docker import --change "$IMPORT_PATH" --change "ENV LANG=C.UTF-8" "$@" \
        "$tmp/rootfs.tar" "$tag" >/dev/null
    rm -f "$tmp/rootfs.tar"
}

if have_image "$BASE_IMAGE"; then
    echo "build: $BASE_IMAGE present (LASP_REBUILD_BASE=1 rebuilds it)"
else
    step "$BASE_IMAGE: mmdebstrap bookworm minbase + python3, docker import"
    debian_image "$BASE_IMAGE" python3,python3-venv,ca-certificates,passwd
    done_step "$(docker run --rm "$BASE_IMAGE" python3 --version)"
fi

if have_image "$PROM_IMAGE"; then
    echo "build: $PROM_IMAGE present"
else
    # Debian's prometheus (/usr/bin/prometheus, /bin is /usr/bin) plus wget for the
    # healthcheck; the compose service gives it its command line.
    step "$PROM_IMAGE: mmdebstrap bookworm minbase + Debian's prometheus, docker import"
    debian_image "$PROM_IMAGE" prometheus,wget --change "WORKDIR /prometheus" \
        --change 'ENTRYPOINT ["/bin/prometheus"]' --change "EXPOSE 9090"
    done_step "$(docker run --rm --entrypoint /bin/prometheus "$PROM_IMAGE" --version 2>&1 | head -n 1)"
fi

# The wheelhouse: the runtime requirements of pyproject.toml (never the dev extra), the build
# backend of `pip install -e .` (setuptools, wheel) and CPU torch. Rebuilt when pyproject changes.
stamp="$WHEELHOUSE/.pyproject-$(sha1sum pyproject.toml | cut -c1-12)"
if [ -f "$stamp" ]; then
    echo "build: $WHEELHOUSE up to date ($(ls "$WHEELHOUSE"/*.whl | wc -l) wheels)"
else
    step "$WHEELHOUSE: pip download of the runtime requirements (cp311, manylinux x86_64)"
    rm -rf "$WHEELHOUSE" && mkdir -p "$WHEELHOUSE"
    python3 - >"$WHEELHOUSE/requirements.txt" <<'EOF'
import tomllib
with open("pyproject.toml", "rb") as f:
    pyproject = tomllib.load(f)
print("\n".join(pyproject["project"]["dependencies"] + pyproject["build-system"]["requires"]))
EOF
    if [ -n "$TORCH_WHEEL" ]; then
        cp "$TORCH_WHEEL" "$WHEELHOUSE/"
        torch_src=(--find-links "$WHEELHOUSE")
    else
        torch_src=(--extra-index-url "$TORCH_INDEX")
    fi
    # The image's python is Debian bookworm's 3.11 on x86_64: wheels only, for that target.
    python3 -m pip download --quiet --disable-pip-version-check --dest "$WHEELHOUSE" \
        --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
        --platform manylinux2014_x86_64 --platform manylinux_2_5_x86_64 --platform any \
        "${torch_src[@]}" -r "$WHEELHOUSE/requirements.txt" >"$tmp/pip.log" 2>&1 \
        || { tail -n 30 "$tmp/pip.log" >&2; echo "build: pip download failed" >&2; exit 1; }
    ls "$WHEELHOUSE"/torch-2.13.0+cpu-*.whl >/dev/null \
        || { echo "build: no CPU torch wheel in $WHEELHOUSE" >&2; exit 1; }
    touch "$stamp"
    done_step "$(ls "$WHEELHOUSE"/*.whl | wc -l) wheels, $(du -sh "$WHEELHOUSE" | cut -f1)"
fi

# The project image. The wheelhouse is served to the build over HTTP on the loopback (the
# build's RUN steps share the host's network) rather than copied into the context: a COPY
# would keep the ~200 MB of wheels in a layer of the image. pip installs with --no-index.
step "$PROJECT_IMAGE: docker build (classic builder, FROM $BASE_IMAGE, offline pip)"
# A fixed port when free: the URL is a build argument, and a new value would miss the cache.
port=$(python3 -c '
import socket, sys
for want in (int(sys.argv[1]), 0):
    try:
        s = socket.socket(); s.bind(("127.0.0.1", want)); print(s.getsockname()[1]); break
    except OSError:
        pass
' "${LASP_WHEELHOUSE_PORT:-38517}")
python3 -m http.server --bind 127.0.0.1 --directory "$WHEELHOUSE" "$port" >"$tmp/http.log" 2>&1 &
server_pid=$!
for _ in $(seq 50); do
    python3 -c "import urllib.request as u; u.urlopen('http://127.0.0.1:$port/', timeout=1)" \
        2>/dev/null && break
    sleep 0.1
done
if ! DOCKER_BUILDKIT=0 docker build --network host --tag "$PROJECT_IMAGE" \
        --build-arg "BASE=$BASE_IMAGE" --build-arg "WHEELHOUSE=http://127.0.0.1:$port/" \
        . >"$tmp/build.log" 2>&1; then
    tail -n 40 "$tmp/build.log" >&2; echo "build: docker build failed (log above)" >&2; exit 1
fi
grep -m 1 '^torch ' "$tmp/build.log" || true
kill "$server_pid" 2>/dev/null || true
server_pid=
size=$(docker image inspect --format '{{.Size}}' "$PROJECT_IMAGE")
done_step "image $(( size / 1000000 )) MB"
echo "build: total $(( $(date +%s) - t_start )) s"
