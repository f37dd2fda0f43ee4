# The image of every calib container in compose.yaml (documentation: not built by the tests).
FROM python:3.11-slim
RUN useradd --system --uid 1000 calib && mkdir -p /srv/calib && chown calib /srv/calib
WORKDIR /opt/calib
COPY . .
RUN pip install --no-cache-dir '.[service,hdf5]'
USER calib
