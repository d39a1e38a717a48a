# One image for every rlnav service; docker-compose.yml picks the subcommand.
FROM python:3.11-slim-bookworm
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
COPY pyproject.toml README.md ./
COPY rlnav ./rlnav
COPY services ./services
COPY scenarios ./scenarios
COPY models ./models
RUN pip install -e .
RUN useradd --create-home rlnav && mkdir -p /data && chown rlnav /data
USER rlnav
ENTRYPOINT ["rlnav"]
