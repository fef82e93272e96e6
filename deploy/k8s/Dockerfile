# The lab (uuv-lab) as a container image for Kubernetes (deploy/k8s/eval-indexed-job.yaml).
# Multi-stage: a Rust build stage, then a slim non-root runtime with the binary, the
# configurations, models and scenarios. Build from the repository root:
#
#   docker build -f deploy/k8s/Dockerfile --build-arg UUV_GIT_DESCRIBE="$(git describe --always --dirty)" -t uuv-lab .
#
# Every pod of one Job runs the same image, so the shards' code version (the binary's hash,
# `uuv_lab::shard::code_version`) agrees and `uuv-lab merge` accepts them.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
ARG UUV_GIT_DESCRIBE=
ENV UUV_GIT_DESCRIBE=${UUV_GIT_DESCRIBE}
RUN cargo build --release --locked -p uuv-lab \
    && install -D target/release/uuv-lab /out/uuv-lab

FROM debian:bookworm-slim AS runtime
RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/uuv uuv \
    && mkdir -p /results && chown uuv:uuv /results
COPY --from=build /out/uuv-lab /usr/local/bin/uuv-lab
COPY --from=build /src/config /opt/uuv/config
COPY --from=build /src/models /opt/uuv/models
COPY --from=build /src/scenarios /opt/uuv/scenarios
WORKDIR /opt/uuv
USER 10001:10001
ENTRYPOINT ["uuv-lab"]
CMD ["--help"]
