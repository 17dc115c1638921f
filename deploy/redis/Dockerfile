# The fleet's session store: Debian's redis-server package on the same local Debian base as the
# service image (scripts/image_base.sh), since no image registry is reachable. Persistence is set
# on the command line (deploy/compose.yaml: append-only file in the /data volume).
ARG BASE=scenepolicy-base:bookworm-amd64
FROM ${BASE}
# Debian's current package of the base's release (the mirror keeps only that version, so no pin).
# hadolint ignore=DL3008
RUN apt-get update -qq \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends redis-server >/dev/null \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin \
 && mkdir -p /data && chown redis:redis /data \
 && redis-server --version
# A new named volume copies /data's owner, so the server runs as Debian's redis user.
# hadolint ignore=DL3066
USER redis
WORKDIR /data
VOLUME /data
EXPOSE 6379
ENTRYPOINT ["redis-server"]
CMD ["--dir", "/data", "--bind", "0.0.0.0", "--protected-mode", "no", "--appendonly", "yes"]
