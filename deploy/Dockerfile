# syntax=docker/dockerfile:1
# Locus server image: built from the workspace, run as a non-root user on a slim
# Debian runtime. Build from the repository root:
#   docker build -f deploy/Dockerfile -t locus-server .
#   docker run -p 50051:50051 -v locus-data:/var/lib/locus locus-server
# The image listens on every interface, so it refuses to start without tokens: give
# it a config with [[auth.tokens]] (-v ./locus.toml:/etc/locus/locus.toml:ro); see
# README "Security on a LAN".

FROM rust:1-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p locus-server -p locus-client \
 && strip target/release/locus-server target/release/locus

FROM debian:bookworm-slim AS runtime
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/locus --shell /usr/sbin/nologin locus \
 && mkdir -p /var/lib/locus /etc/locus \
 && chown locus:locus /var/lib/locus
COPY --from=build /src/target/release/locus-server /src/target/release/locus /usr/local/bin/
COPY etc/default.toml /etc/locus/locus.toml
USER 10001:10001
VOLUME ["/var/lib/locus"]
EXPOSE 50051
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
  CMD ["locus", "health", "--server", "http://127.0.0.1:50051", "--connect-timeout", "2"]
ENTRYPOINT ["locus-server", "--listen", "0.0.0.0:50051", "--config", "/etc/locus/locus.toml", "--data-dir", "/var/lib/locus"]
