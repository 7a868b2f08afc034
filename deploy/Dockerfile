# Image for deploy/compose.yaml: the project installed into a virtual environment.
FROM python:3.11-slim
WORKDIR /opt/adfq-train
COPY pyproject.toml README.md ./
COPY adfq ./adfq
COPY services ./services
COPY envs ./envs
# EXTRAS='[ray]' adds Ray, for deploy/kuberay/ (launch --backend ray).
ARG EXTRAS=""
RUN python -m venv /opt/venv && /opt/venv/bin/pip install --no-cache-dir ".${EXTRAS}"
ENV PATH=/opt/venv/bin:$PATH OMP_NUM_THREADS=1
ENTRYPOINT []
CMD ["adfq-train", "--help"]
