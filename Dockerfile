# The surgvil-label library and CLI with the pipeline's system packages.
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 ffmpeg \
 && rm -rf /var/lib/apt/lists/*
# Point this at a CPU-only torch index to keep the image small; the default takes PyPI's torch.
ARG PIP_EXTRA_INDEX_URL=""
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY surgvil_label surgvil_label
COPY api api
COPY workers workers
COPY ui ui
RUN pip install --no-cache-dir -c constraints.txt '.[all]'
ENV MUJOCO_GL=egl
ENTRYPOINT ["surgvil-label"]
