# The planner side: the planner service, the planners, the model (CPU torch). No SUMO.
#   docker build -f docker/planner.Dockerfile -t p2dbm-planner .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
# CPU-only torch first, from the PyTorch index (the PyPI default pulls a CUDA build)
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0"
COPY pyproject.toml README.md ./
COPY p2dbm_cli/ p2dbm_cli/
COPY bridge/ bridge/
COPY planner_service/ planner_service/
COPY sumo_scenarios/ sumo_scenarios/
# the project itself: its dependencies are pinned in pyproject.toml
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[planner]" \
    && python -c "import zenoh, planner_service.service, p2dbm_cli" \
    && if python -c "import libsumo" 2>/dev/null; then echo "SUMO must not be in the planner image" >&2; exit 1; fi

RUN useradd --create-home --uid 10001 p2dbm
USER 10001
ENTRYPOINT ["p2dbm"]
CMD ["serve", "--planner", "p2dbm_route", "--connect", "tcp/router:7447"]
