# The swarmlab station image. Two ways to one runtime stage, so that what is tested is what ships:
#   docker build -f docker/Dockerfile -t swarmlab .
#       the standard build: a Debian bookworm Rust builder runs docker/build.sh (the same script
#       CI runs) and the slim bookworm runtime below takes its binary;
#   docker/build.sh image-host
#       a site without a registry: docker/base-images.sh creates debian:bookworm-slim locally,
#       the binary is built on the host (Debian bookworm, same glibc) into dist/, and
#       --build-arg SWARMLAB_BINARY=host copies it into the same runtime stage.
# Needs BuildKit (DOCKER_BUILDKIT=1 or buildx): only the stages the runtime uses are built.
# --build-arg SWARMLAB_FEATURES=vision (the default) builds with the camera pipeline and adds
# Debian's OpenCV libraries to the runtime; an empty value gives the simulated-camera image.
# Secrets (link.master_secret, a robot's key, http.token) are never part of the image: give them
# at run time (SWARMLAB__LINK__MASTER_SECRET / SWARMLAB_ROBOT_KEY / SWARMLAB__HTTP__TOKEN, or
# *_FILE naming a secret file; robot-sim --key-file).

ARG SWARMLAB_BINARY=builder
ARG SWARMLAB_FEATURES=vision

FROM rust:1-bookworm AS builder
ARG SWARMLAB_FEATURES
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY .cargo .cargo
COPY firmware firmware
# a workspace member: cargo needs its manifest (the image does not build it)
COPY python python
COPY benches benches
COPY src src
COPY web web
COPY config config
COPY scripts scripts
COPY docker/build.sh docker/build.sh
ENV SWARMLAB_OUT=/out SWARMLAB_FEATURES=${SWARMLAB_FEATURES}
RUN bash docker/build.sh build

# The binary built on the host by `docker/build.sh host` (dist/swarmlab).
FROM scratch AS host
COPY dist/swarmlab /out/swarmlab

FROM ${SWARMLAB_BINARY} AS binary

FROM debian:bookworm-slim AS runtime
ARG SWARMLAB_FEATURES
COPY docker/build.sh /usr/local/share/swarmlab/build.sh
COPY docker/entrypoint.sh /usr/local/bin/swarmlab-entrypoint
RUN SWARMLAB_FEATURES="${SWARMLAB_FEATURES}" bash /usr/local/share/swarmlab/build.sh runtime-deps \
    && groupadd --system --gid 10001 swarmlab \
    && useradd --system --uid 10001 --gid swarmlab --home-dir /var/lib/swarmlab --create-home swarmlab \
    && mkdir -p /var/lib/swarmlab/data && chown -R swarmlab:swarmlab /var/lib/swarmlab
COPY --from=binary /out/swarmlab /usr/local/bin/swarmlab
COPY config /etc/swarmlab
WORKDIR /var/lib/swarmlab
# Trial recordings; environment overrides are SWARMLAB__SECTION__KEY (see src/config/env.rs).
ENV SWARMLAB__STATION__DATA_ROOT=/var/lib/swarmlab/data
VOLUME ["/var/lib/swarmlab/data"]
# 8080: HTTP API and UI; 7400: robot links (TCP); 7401: pose streams of simulated robots in
# other containers (TCP; not with a real camera). The station listens on nothing else.
EXPOSE 8080 7400 7401
USER swarmlab:swarmlab
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/api/v1/health || exit 1
# tini as PID 1 forwards SIGTERM to the station; the entrypoint reads *_FILE secrets.
ENTRYPOINT ["/usr/bin/tini", "--", "/usr/local/bin/swarmlab-entrypoint"]
# The scenario presets the API offers are the image's copy of config/scenarios.
CMD ["serve", "--scenarios", "/etc/swarmlab/scenarios", "--set", "station.listen=\"0.0.0.0:7400\""]
