# syntax=docker/dockerfile:1
# The Physeme image: physeme-worker and physeme-model (C++), the physeme package (CLI,
# REST service with its dashboard, job runner, Ray driver) in a virtual environment.
#
#   docker build -f deploy/container/Dockerfile -t physeme:0.1.0 .     (from the repo root)
#
# Two stages:
#   build    Debian 12 with the tool chain. It runs deploy/setup.sh, the very script CI
#            runs before the tests (`make test`): system packages, the virtual
#            environment with the pinned dependencies, the protocol classes, the C++
#            build, the dashboard's npm build. So every step here is exercised by CI.
#   runtime  Debian 12 slim with only the shared libraries the binaries need
#            (runtime-packages.txt, checked against `ldd` by tests/web/test_deploy.py),
#            the virtual environment, the two binaries and the built page.
# Paths are the same in both stages (/opt/physeme): the virtual environment is not
# relocatable and its editable install points at /opt/physeme/orchestrator/src.

ARG DEBIAN_RELEASE=bookworm

FROM debian:${DEBIAN_RELEASE} AS build
ENV DEBIAN_FRONTEND=noninteractive \
    PHYSEME_VENV=/opt/physeme/.venv \
    PHYSEME_BUILD_DIR=/opt/physeme/build
WORKDIR /opt/physeme
# setup.sh installs what it lacks with apt-get (as root here: no sudo needed).
COPY . .
RUN deploy/setup.sh \
 && rm -rf orchestrator/web/node_modules /opt/physeme/build/workers/CMakeFiles

FROM debian:${DEBIAN_RELEASE}-slim AS runtime
ENV DEBIAN_FRONTEND=noninteractive
COPY deploy/container/runtime-packages.txt /tmp/runtime-packages.txt
RUN apt-get update -qq \
 && grep -v '^#' /tmp/runtime-packages.txt | xargs apt-get install -y -qq --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt \
 && useradd --system --create-home --home-dir /var/lib/physeme --uid 10001 physeme
COPY --from=build /opt/physeme/.venv /opt/physeme/.venv
COPY --from=build /opt/physeme/orchestrator /opt/physeme/orchestrator
COPY --from=build /opt/physeme/deploy /opt/physeme/deploy
COPY --from=build /opt/physeme/build/workers/physeme-worker /opt/physeme/build/workers/physeme-model /opt/physeme/build/workers/
ENV PATH=/opt/physeme/.venv/bin:/opt/physeme/build/workers:$PATH \
    PHYSEME_WORKER_BINARY=/opt/physeme/build/workers/physeme-worker \
    XDG_DATA_HOME=/var/lib/physeme \
    PHYSEME_API_HOST=0.0.0.0 \
    PHYSEME_API_PORT=8080
USER physeme
WORKDIR /var/lib/physeme
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s \
  CMD ["python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8080/healthz').status != 200)"]
ENTRYPOINT ["physeme"]
CMD ["serve"]
