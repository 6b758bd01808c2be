# phenoplan service image: build with cargo, run as a non-root user on a slim base.
# Build from the repository root:  docker build -f docker/Dockerfile -t phenoplan .
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs ./
COPY src ./src
COPY migrations ./migrations
COPY benches ./benches
COPY api ./api
# The simulator embeds data/sorghum_2018.csv (include_str!), so the build needs data/.
COPY data ./data
RUN cargo build --release --locked --bin phenoplan

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/phenoplan --create-home phenoplan
COPY --from=build /src/target/release/phenoplan /usr/local/bin/phenoplan
USER phenoplan
WORKDIR /var/lib/phenoplan
# Inside a container the service must listen on all interfaces; set PHENOPLAN_AUTH_TOKEN
# (or pass --allow-unauthenticated on a trusted network).
ENV PHENOPLAN_LISTEN=0.0.0.0:8080 \
    DATABASE_URL=/var/lib/phenoplan/phenoplan.db
# The SQLite file lives here: mount a volume to keep it (docker run -v phenoplan-data:/var/lib/phenoplan).
VOLUME /var/lib/phenoplan
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["phenoplan"]
CMD ["serve"]
