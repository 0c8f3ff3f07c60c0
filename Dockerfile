# mrairc-rt controller daemon (SIL stage by default), reachable from the host on ports 5555/5556.
#
#   docker build -t mrairc-rt .
#   docker run --rm -p 5555:5555 -p 5556:5556 mrairc-rt                      # works anywhere, best effort
#
# Real time: the daemon asks for SCHED_FIFO (cfg.loop.sched_fifo_priority, 80), pins its loop to one CPU
# (cfg.loop.cpu, default: the last CPU of the container's cpuset), mlockall()s its memory and holds
# /dev/cpu_dma_latency at 0. In a default container each of these is refused; the daemon then prints a
# warning per step on stderr (also listed in `status`) and runs anyway, with worse timing. To grant them:
#
#   docker run --rm -p 5555:5555 -p 5556:5556 \
#       --cap-add SYS_NICE --ulimit rtprio=99 --ulimit memlock=-1 \
#       --cpuset-cpus 2,3 --device /dev/cpu_dma_latency \
#       mrairc-rt
#
#   --cap-add SYS_NICE --ulimit rtprio=99   SCHED_FIFO (priorities up to 99)
#   --ulimit memlock=-1                     lets mlockall(MCL_CURRENT|MCL_FUTURE) succeed (or --cap-add IPC_LOCK);
#                                           without either the daemon skips mlockall rather than risk failing
#                                           allocations later
#   --cpuset-cpus 2,3                       the container's CPUs: the loop takes the last one (3), ZeroMQ's I/O
#                                           thread and the metrics worker the others (set cfg.loop.cpu to choose)
#   --device /dev/cpu_dma_latency           optional: hold the CPUs out of deep C-states while the daemon runs
#
# The host must allow real-time runtime for the container: with cgroup v1 RT group scheduling
# (CONFIG_RT_GROUP_SCHED) also pass --cpu-rt-runtime=950000 (and run dockerd with --cpu-rt-runtime).
# Isolating the loop's CPU on the host (isolcpus=/nohz_full= on the kernel command line) helps most.
#
# `docker stop` sends SIGTERM: the daemon ramps the drive to the safe value over cfg.loop.ramp_to_safe_s,
# closes the HAL, prints a final {"event": "exit", ...} JSON line and exits 0 (well inside the 10 s grace).
# Overrides: append daemon arguments, e.g. `... mrairc-rt daemon --command-endpoint tcp://0.0.0.0:5555
# --telemetry-endpoint tcp://0.0.0.0:5556 --set hal.sil.load_g=1000`.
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
    && useradd --system --no-create-home mrairc

# ROUTER (commands) and PUB (telemetry); see docs/protocol.md
EXPOSE 5555 5556
STOPSIGNAL SIGTERM

# Runs as root inside the container so that the capabilities granted above (SYS_NICE, IPC_LOCK) apply;
# use `--user mrairc` when none are granted.
# Configuration: the installed package's configs/default.yaml (or $MRAIRC_CONFIG_DIR/default.yaml).
CMD ["mrairc-rt", "daemon", "--command-endpoint", "tcp://0.0.0.0:5555", "--telemetry-endpoint", "tcp://0.0.0.0:5556"]
