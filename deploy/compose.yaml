# docker compose: PostgreSQL, two calib serve replicas behind nginx at /calib, a Dask scheduler and two
# workers (documentation: not run by the tests). `docker compose up -d`, then make a token with
#   docker compose run --rm api-1 calib token create --data-dir /srv/calib --name lab --role calibrate
# Every calib container shares the captures volume (/srv/calib); the registry is PostgreSQL's.
x-calib: &calib
  build: {context: .., dockerfile: deploy/Dockerfile}
  environment:
    CALIB_DATABASE_URL_FILE: /run/secrets/database-url
  secrets: [database-url]
  volumes: [captures:/srv/calib]
  depends_on:
    db: {condition: service_healthy}
    scheduler: {condition: service_started}

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: calib
      POSTGRES_DB: calib
      POSTGRES_PASSWORD_FILE: /run/secrets/database-password
    secrets: [database-password]
    volumes: [registry:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "calib"], interval: 5s, retries: 10}
  scheduler:
    <<: *calib
    depends_on: {}
    command: dask scheduler --host 0.0.0.0 --port 8786 --no-dashboard
  worker:
    <<: *calib
    depends_on: [scheduler]
    deploy: {replicas: 2}
    command: dask worker tcp://scheduler:8786 --nworkers 1 --nthreads 1 --no-dashboard
  api-1:
    <<: *calib
    command: calib serve --host 0.0.0.0 --port 8000 --data-dir /srv/calib --scheduler tcp://scheduler:8786
             --root-path /calib --allowed-host calib.lab --lease-s 30
    healthcheck: {test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/readyz')"]}
  api-2:
    <<: *calib
    command: calib serve --host 0.0.0.0 --port 8000 --data-dir /srv/calib --scheduler tcp://scheduler:8786
             --root-path /calib --allowed-host calib.lab --lease-s 30
    healthcheck: {test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/readyz')"]}
  proxy:
    image: nginx:1.27
    ports: ["80:80"]
    volumes: [./nginx.conf:/etc/nginx/conf.d/default.conf:ro]
    depends_on: [api-1, api-2]

volumes:
  registry: {}
  captures: {}

secrets:
  database-url: {file: ./secrets/database-url}          # postgresql://calib:SECRET@db:5432/calib
  database-password: {file: ./secrets/database-password}
