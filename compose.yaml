# swarmlab with Docker Compose (v1 `docker-compose` or the v2 plugin).
#   export SWARMLAB_MASTER_SECRET=$(openssl rand -hex 16) SWARMLAB_API_TOKEN=$(openssl rand -hex 16)
#   for i in 1 2 3 4; do export SWARMLAB_ROBOT_KEY_$i=$(docker run --rm -e SWARMLAB__LINK__MASTER_SECRET="$SWARMLAB_MASTER_SECRET" \
#     swarmlab:latest link key --id $i); done     # each robot container gets only its own key
#   docker compose up -d              station + four simulated robots over the compose network,
#                                     observed and steered in closed loop (docs/deployment.md);
#                                     dashboard and API on http://127.0.0.1:8080 (the host only)
#   docker compose --profile lab up   station-lab: real camera and robots (config/lab.toml)
# The image is built by docker/Dockerfile (docker/build.sh image-host without a registry).
# Secrets come from the environment at run time and are never part of the image; the image's
# entrypoint also takes SWARMLAB__LINK__MASTER_SECRET_FILE / SWARMLAB__HTTP__TOKEN_FILE naming a
# mounted secret file instead.

x-image: &image
  image: ${SWARMLAB_IMAGE:-swarmlab:latest}
  build:
    context: .
    dockerfile: docker/Dockerfile

x-robot: &robot
  <<: *image
  restart: unless-stopped
  depends_on:
    station:
      condition: service_started
  networks: [swarm]
  stop_grace_period: 5s
  # the image's health check probes the station's API, which a robot does not serve
  healthcheck:
    disable: true

services:
  station:
    <<: *image
    # --idle: trials are started from the dashboard or POST /api/v1/trials
    command:
      - serve
      - --idle
      - --scenarios
      - /etc/swarmlab/scenarios
      - --set
      - station.listen="0.0.0.0:7400"
      - --set
      - station.spawn_sim_robots=false
      - --set
      - http.listen="0.0.0.0:8080"
      # the robot-sims publish their true poses here (the robot port + 1, robot-sim's default);
      # the station's simulated camera observes them as it observes its own simulated robots
      - --set
      - camera.pose_listen="0.0.0.0:7401"
    environment:
      SWARMLAB__STATION__CONNECT_TIMEOUT_S: "60"
      # robots connect over the compose network (not loopback): they must authenticate, each
      # with its own key derived from this master secret (which no robot container gets)
      SWARMLAB__LINK__MASTER_SECRET: ${SWARMLAB_MASTER_SECRET:?set SWARMLAB_MASTER_SECRET (the robots' keys derive from it)}
      # the API listens beyond the container's loopback, so writes need the bearer token
      SWARMLAB__HTTP__TOKEN: ${SWARMLAB_API_TOKEN:?set SWARMLAB_API_TOKEN (16+ characters)}
      SWARMLAB__STATION__DATA_ROOT: /var/lib/swarmlab/data
    volumes:
      - trials:/var/lib/swarmlab/data
    # Published on the host's loopback only; 7400 and 7401 stay on the compose network.
    ports:
      - "127.0.0.1:${SWARMLAB_HTTP_PORT:-8080}:8080"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/api/v1/health"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    # the station stops within 2 s of SIGTERM; the grace period leaves margin before SIGKILL
    stop_grace_period: 5s
    networks: [swarm]

  # Each robot starts where the station's own simulated robot would (robots.initial, or the
  # circle); --x/--y/--theta place it elsewhere (negative values as --x=-0.5). Its pose goes to
  # station:7401, the station's port + 1.
  robot-1:
    <<: *robot
    environment: { SWARMLAB_ROBOT_KEY: "${SWARMLAB_ROBOT_KEY_1:?set SWARMLAB_ROBOT_KEY_1 (swarmlab link key --id 1)}" }
    command: [robot-sim, --id, "1", --station, "station:7400"]
  robot-2:
    <<: *robot
    environment: { SWARMLAB_ROBOT_KEY: "${SWARMLAB_ROBOT_KEY_2:?set SWARMLAB_ROBOT_KEY_2 (swarmlab link key --id 2)}" }
    command: [robot-sim, --id, "2", --station, "station:7400"]
  robot-3:
    <<: *robot
    environment: { SWARMLAB_ROBOT_KEY: "${SWARMLAB_ROBOT_KEY_3:?set SWARMLAB_ROBOT_KEY_3 (swarmlab link key --id 3)}" }
    command: [robot-sim, --id, "3", --station, "station:7400"]
  robot-4:
    <<: *robot
    environment: { SWARMLAB_ROBOT_KEY: "${SWARMLAB_ROBOT_KEY_4:?set SWARMLAB_ROBOT_KEY_4 (swarmlab link key --id 4)}" }
    command: [robot-sim, --id, "4", --station, "station:7400"]

  station-lab:
    <<: *image
    profiles: [lab]
    command: [serve, /etc/swarmlab/lab.toml, --scenarios, /etc/swarmlab/scenarios]
    environment:
      SWARMLAB__STATION__DATA_ROOT: /var/lib/swarmlab/data
      # The HTTP API is published beyond loopback, so it needs a bearer token.
      SWARMLAB__HTTP__TOKEN: ${SWARMLAB_API_TOKEN:?set SWARMLAB_API_TOKEN for the lab profile}
      SWARMLAB__LINK__MASTER_SECRET: ${SWARMLAB_MASTER_SECRET:?set SWARMLAB_MASTER_SECRET for the lab profile}
    devices:
      - /dev/video0:/dev/video0
    group_add: [video]
    volumes:
      - trials:/var/lib/swarmlab/data
    ports:
      - "7400:7400"
      - "8080:8080"
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/api/v1/health"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    stop_grace_period: 5s

networks:
  swarm: {}

volumes:
  trials: {}
