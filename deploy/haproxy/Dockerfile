# The fleet's load balancer: Debian's HAProxy package on the same local Debian base as the
# service image (scripts/image_base.sh), since no image registry is reachable. The configuration
# is mounted (deploy/haproxy/haproxy.cfg), not baked in.
ARG BASE=scenepolicy-base:bookworm-amd64
FROM ${BASE}
# Debian's current package of the base's release (the mirror keeps only that version, so no pin).
# hadolint ignore=DL3008
RUN apt-get update -qq \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends haproxy >/dev/null \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin \
 && haproxy -v
# Debian's package makes the haproxy user; the listen port is above 1024, so no root is needed.
# hadolint ignore=DL3066
USER haproxy
EXPOSE 8080
STOPSIGNAL SIGUSR1
ENTRYPOINT ["haproxy", "-W", "-db", "-f", "/etc/haproxy/haproxy.cfg"]
