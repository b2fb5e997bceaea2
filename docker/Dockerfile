# syntax=docker/dockerfile:1
# The swarmlab station image: a Debian bookworm builder runs docker/build.sh (the same script CI
# runs), a slim bookworm runtime holds the binary, the default configuration and a data volume.
#   docker build -f docker/Dockerfile -t swarmlab .

FROM rust:1-bookworm AS builder
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY .cargo .cargo
COPY firmware firmware
COPY benches benches
COPY src src
COPY config config
COPY scripts scripts
COPY docker/build.sh docker/build.sh
ENV SWARMLAB_OUT=/out
RUN bash docker/build.sh build

FROM debian:bookworm-slim AS runtime
COPY docker/build.sh /usr/local/share/swarmlab/build.sh
RUN bash /usr/local/share/swarmlab/build.sh runtime-deps \
    && groupadd --system --gid 10001 swarmlab \
    && useradd --system --uid 10001 --gid swarmlab --home-dir /var/lib/swarmlab --create-home swarmlab \
    && mkdir -p /var/lib/swarmlab/data && chown -R swarmlab:swarmlab /var/lib/swarmlab
COPY --from=builder /out/swarmlab /usr/local/bin/swarmlab
COPY config /etc/swarmlab
WORKDIR /var/lib/swarmlab
# Trial recordings; environment overrides are SWARMLAB__SECTION__KEY (see src/config/env.rs).
ENV SWARMLAB__STATION__DATA_ROOT=/var/lib/swarmlab/data
VOLUME ["/var/lib/swarmlab/data"]
# 8080: HTTP API and UI; 7400: robot links (TCP).
EXPOSE 8080 7400
USER swarmlab:swarmlab
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/api/v1/health || exit 1
ENTRYPOINT ["/usr/bin/tini", "--", "/usr/local/bin/swarmlab"]
CMD ["serve", "--set", "station.listen=\"0.0.0.0:7400\""]
