# Two phenoplan instances on one PostgreSQL database.
#   PHENOPLAN_AUTH_TOKEN=change-me docker compose -f docker/compose.yaml up --build
# Instance a listens on localhost:8081, instance b on localhost:8082; put a load balancer in front
# of both (any HTTP balancer: the instances share all state through PostgreSQL).
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: phenoplan
      POSTGRES_PASSWORD: phenoplan
      POSTGRES_DB: phenoplan
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U phenoplan -d phenoplan"]
      interval: 5s
      timeout: 3s
      retries: 10

  phenoplan-a: &phenoplan
    build:
      context: ..
      dockerfile: docker/Dockerfile
    environment:
      DATABASE_URL: postgres://phenoplan:phenoplan@postgres:5432/phenoplan
      PHENOPLAN_LISTEN: 0.0.0.0:8080
      PHENOPLAN_AUTH_TOKEN: ${PHENOPLAN_AUTH_TOKEN:?set PHENOPLAN_AUTH_TOKEN}
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "127.0.0.1:8081:8080"

  phenoplan-b:
    <<: *phenoplan
    ports:
      - "127.0.0.1:8082:8080"

volumes:
  pgdata:
