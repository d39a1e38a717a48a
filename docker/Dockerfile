# Two images from one build: `rlnav` for every rlnav service (docker-compose.yml picks the subcommand)
# and `ros1` on top of it for the ROS 1 bridge, which needs Debian's ROS packages.
FROM python:3.11-slim-bookworm AS rlnav
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
COPY pyproject.toml README.md requirements.lock ./
COPY rlnav ./rlnav
COPY services ./services
COPY scenarios ./scenarios
COPY models ./models
# every extra (sim, trainer, dashboard...) at the lock's pins; a robot needs only the plain install
RUN pip install -c requirements.lock -e '.[all]'
# uid 1000: the owner a Compose secret or certificate from the host must have (bind mounts keep it).
# /models holds the shipped model; Docker copies it into the empty models volume on first use, and
# the trainer's best model replaces it there.
RUN useradd --uid 1000 --create-home rlnav && mkdir -p /data /models \
    && cp models/dqn_default.rlnav /models/dqn.rlnav && chown -R rlnav /data /models
USER rlnav
ENTRYPOINT ["rlnav"]

FROM rlnav AS ros1
USER root
# the ROS lines of the test machine's package list (roscore, rospy, the messages, python3-venv)
COPY .ci/system-packages.txt /tmp/
RUN apt-get update \
    && apt-get install -y --no-install-recommends $(grep -E '^(ros-|python3-)' /tmp/system-packages.txt | cut -d' ' -f1) \
    && rm -rf /var/lib/apt/lists/* /tmp/system-packages.txt
RUN python -m services.bridges.rosenv && chown -R rlnav /app/.venv-ros
USER rlnav
