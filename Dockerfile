# corkit on CPU: `docker build -t corkit . && docker run --rm corkit envs list`
# (.dockerignore keeps .venv, .corkit/, runs and dataset content out of the build context)
FROM python:3.11-slim
# corkit renders nothing (the tasks have no render modes, plots use matplotlib's Agg), so no
# MUJOCO_GL backend is set. MPLCONFIGDIR: a writable cache when run with --user.
ENV PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1 MPLBACKEND=Agg MPLCONFIGDIR=/tmp/matplotlib
# libgl1 / libglib2.0-0: a safety net for the GUI-capable wheels (mujoco imports glfw, pygame);
# the simulation itself links no GL library.
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/corkit
# The CPU wheel of torch first, so the package's open torch range installs nothing more.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY corkit ./corkit
COPY pipelines ./pipelines
RUN pip install .
WORKDIR /work
ENTRYPOINT ["corkit"]
CMD ["--help"]
