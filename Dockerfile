# The image a Ray cluster runs: the project installed, running as a non-root user.
# Build: docker build -t stlmarl .    (torch comes from the CPU wheel index, not the CUDA build)
FROM python:3.11-slim-bookworm

ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1

RUN useradd --create-home --uid 1000 --user-group --shell /bin/bash ray
WORKDIR /home/ray/app

# Dependencies first (cached while only the sources change).
COPY --chown=ray:ray pyproject.toml README.md ./
RUN pip install --extra-index-url "${TORCH_INDEX_URL}" "torch==2.13.*"

COPY --chown=ray:ray stlmarl ./stlmarl
COPY --chown=ray:ray envs ./envs
COPY --chown=ray:ray callbacks ./callbacks
COPY --chown=ray:ray jobs ./jobs
COPY --chown=ray:ray platform ./platform
RUN pip install --extra-index-url "${TORCH_INDEX_URL}" .

USER 1000:1000
CMD ["python", "-m", "jobs.stl_demo"]
