# qstore API (and worker) image. The same commands run without Docker: see docs/guides/postgresql.md.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
WORKDIR /srv/qstore

COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY qstore_lab ./qstore_lab
COPY migrations ./migrations
RUN pip install --no-cache-dir -e ".[postgres]"

EXPOSE 8000
# `qstore serve` upgrades the schema to head before it starts serving.
CMD ["qstore", "serve", "--host", "0.0.0.0", "--port", "8000"]
