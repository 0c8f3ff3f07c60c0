# mrairc-rt controller daemon (SIL stage by default), as a non-root user, with a HEALTHCHECK.
#
#   docker build -t mrairc-rt .
#   docker run --rm mrairc-rt                  # default.yaml: binds 127.0.0.1 only (reachable inside the container)
#
# On a lab network (README "On a lab network", docs/protocol.md "Authentication"): CURVE keys and roles, both
# sockets on every interface of the container, keys mounted read-only at /etc/mrairc/keys:
#
#   mrairc-rt keys --dir keys server && mrairc-rt keys --dir keys --role operator alice
#   chown 10001 keys/server.key_secret          # the container's user (uid 10001) must read the daemon's secret
#   docker run --rm -p 5555:5555 -p 5556:5556 -v $PWD/keys:/etc/mrairc/keys:ro \
#       -e MRAIRC_CONFIG=lab-network.yaml mrairc-rt
#
# There is no unauthenticated wildcard bind by default: the daemon refuses to bind a non-loopback address
# without CURVE (exit 2, naming zmq.auth.enabled) unless zmq.auth.allow_insecure_non_loopback is true.
#
# Real time: the daemon asks for SCHED_FIFO (cfg.loop.sched_fifo_priority, 80), pins its loop to one CPU
# (cfg.loop.cpu, default: the last CPU of the container's cpuset), mlockall()s its memory and holds
# /dev/cpu_dma_latency at 0. In a default container each of these is refused; the daemon then prints a
# warning per step on stderr (also listed in `status`) and runs anyway, with worse timing. To grant them:
#
#   docker run --rm ... --ulimit rtprio=99 --ulimit memlock=-1 --cpuset-cpus 2,3 mrairc-rt
#
#   --ulimit rtprio=99                      SCHED_FIFO (priorities up to 99) for the non-root user: RLIMIT_RTPRIO
#                                           is what lets an unprivileged process ask for it
#   --ulimit memlock=-1                     lets mlockall(MCL_CURRENT|MCL_FUTURE) succeed; without it the daemon
#                                           skips mlockall rather than risk failing allocations later
#   --cpuset-cpus 2,3                       the container's CPUs: the loop takes the last one (3), ZeroMQ's I/O
#                                           thread and the metrics worker the others (set cfg.loop.cpu to choose)
#   --device /dev/cpu_dma_latency           optional: hold the CPUs out of deep C-states while the daemon runs
#                                           (the device is root's: add --user root, which also makes
#                                           --cap-add SYS_NICE / IPC_LOCK effective, at the cost of running as root)
#
# The host must allow real-time runtime for the container: with cgroup v1 RT group scheduling
# (CONFIG_RT_GROUP_SCHED) also pass --cpu-rt-runtime=950000 (and run dockerd with --cpu-rt-runtime).
# Isolating the loop's CPU on the host (isolcpus=/nohz_full= on the kernel command line) helps most.
#
# `docker stop` sends SIGTERM: the daemon ramps the drive to the safe value over cfg.loop.ramp_to_safe_s,
# closes the HAL, prints a final {"event": "exit", ...} JSON line and exits 0 (well inside the 10 s grace).
# Overrides: MRAIRC_CONFIG names the config (a shipped one by name, or a mounted file), used by the daemon and
# by the HEALTHCHECK alike; or give a command after the image name, e.g.
# `docker run ... mrairc-rt mrairc-rt daemon --set hal.sil.load_g=1000` (the HEALTHCHECK still probes the endpoint
# of $MRAIRC_CONFIG, so keep the two consistent).
# Configs: `pip install .` ships configs/ inside the package (mrairc_rt/configs, see pyproject.toml), so the
# daemon finds default.yaml and schedule.yaml with no --config. To use your own, mount a directory with the same
# files and point MRAIRC_CONFIG_DIR at it (`-v $PWD/myconfigs:/configs -e MRAIRC_CONFIG_DIR=/configs`), or pass
# --config FILE (a relative controller.mmst.schedule_file is still looked up in the configs directory).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
# only what the package needs (keeps a local .venv, .git, caches out of the image)
COPY pyproject.toml README.md ./
COPY hal ./hal
COPY mrairc_rt ./mrairc_rt
# configs/ goes into the wheel as package data (mrairc_rt/configs)
COPY configs ./configs
RUN pip install . \
    && useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin mrairc \
    && mkdir -p /etc/mrairc/keys

# ROUTER (commands) and PUB (telemetry); see docs/protocol.md
EXPOSE 5555 5556
STOPSIGNAL SIGTERM
USER mrairc
WORKDIR /tmp
# default.yaml: loopback endpoints, no authentication; lab-network.yaml: 0.0.0.0 with CURVE (keys above)
ENV MRAIRC_CONFIG=default.yaml

# one status request with a 2 s timeout (with CURVE, the probe uses the daemon's own key pair: an observer key)
HEALTHCHECK --interval=30s --timeout=10s --start-period=90s --retries=3 \
    CMD mrairc-rt probe --config "$MRAIRC_CONFIG" --timeout 2 || exit 1
# `exec`: the daemon replaces the shell, so it receives `docker stop`'s SIGTERM itself
CMD exec mrairc-rt daemon --config "$MRAIRC_CONFIG"
