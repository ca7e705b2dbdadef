# The SUMO side: libsumo + the bridge + the Zenoh client. No torch (see pyproject "sim" extra).
#   docker build -f docker/bridge.Dockerfile -t p2dbm-bridge .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY p2dbm_cli/ p2dbm_cli/
COPY bridge/ bridge/
COPY planner_service/ planner_service/
COPY sumo_scenarios/ sumo_scenarios/
# the project itself: its dependencies are pinned in pyproject.toml
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[sim]" \
    && python -c "import libsumo, zenoh, bridge.client, p2dbm_cli" \
    && if python -c "import torch" 2>/dev/null; then echo "torch must not be in the bridge image" >&2; exit 1; fi

RUN useradd --create-home --uid 10001 p2dbm && mkdir /runs && chown p2dbm /runs
USER 10001
VOLUME ["/runs"]
ENTRYPOINT ["p2dbm"]
CMD ["run", "--help"]
