# One image per host role: EXTRAS picks what is installed.
#   GPU server: --build-arg EXTRAS=audio2bs,inverse   (torch; use a CUDA base image for a GPU)
#   Jetson:     --build-arg EXTRAS=actuation,vision   (no torch)
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG EXTRAS=actuation,vision
# libgl/glib: mediapipe pulls in opencv-contrib-python, which links them.
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/morpheus
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY morpheus ./morpheus
COPY twin ./twin
COPY models ./models
RUN pip install --no-cache-dir ".[${EXTRAS}]"
ENTRYPOINT ["morpheus"]
