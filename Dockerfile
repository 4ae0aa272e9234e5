# One image for every platoon-sim process (coordinator, world, recorder, robots).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY protocol protocol
COPY world world
COPY robot_agent robot_agent
COPY coordinator coordinator
COPY recorder recorder
COPY scenarios scenarios
RUN pip install --no-cache-dir -e .
ENV PYTHONUNBUFFERED=1
ENTRYPOINT []
CMD ["platoon", "--help"]
