# One image for every role of a swarm: router, tap, sim, agents.
#   docker build -f deploy/Dockerfile -t swarm .
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY protocol protocol
COPY agents agents
COPY sim sim
COPY swarm swarm
RUN pip install --no-cache-dir .
# Results of the tap land here; mount a volume to keep them.
VOLUME /runs
ENTRYPOINT []
CMD ["swarm", "--help"]
