# One image for the API, the workers and the migrate step (see docker-compose.yml).
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libglvnd0 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY services ./services
COPY workers ./workers
COPY api ./api
COPY migrations ./migrations
RUN pip install --no-cache-dir -e .
ENV POSETRELLIS_HOME=/data PYOPENGL_PLATFORM=egl
