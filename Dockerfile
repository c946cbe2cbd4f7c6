# corkit on CPU: `docker build -t corkit . && docker run --rm corkit envs list`
FROM python:3.11-slim
ENV PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1 MUJOCO_GL=egl
# MuJoCo needs libGL at import time even when nothing is rendered.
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
