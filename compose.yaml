# swarmlab with Docker Compose.
#   docker compose up                 station + four simulated robots over the compose network
#   docker compose --profile lab up   station-lab: real camera and robots (config/lab.toml)
# The images are built by docker/Dockerfile, whose build steps live in docker/build.sh.

x-image: &image
  image: swarmlab:latest
  build:
    context: .
    dockerfile: docker/Dockerfile

x-robot: &robot
  <<: *image
  restart: unless-stopped
  environment:
    # the robots answer the station's HMAC challenge with the fleet secret
    SWARMLAB__LINK__FLEET_SECRET: ${SWARMLAB_FLEET_SECRET:-compose-sim-fleet-secret}
  depends_on:
    station:
      condition: service_started
  networks: [swarm]

services:
  station:
    <<: *image
    command:
      - serve
      - --set
      - station.listen="0.0.0.0:7400"
      - --set
      - station.spawn_sim_robots=false
    environment:
      SWARMLAB__STATION__CONNECT_TIMEOUT_S: "60"
      # robots connect over the compose network (not loopback): they must authenticate
      SWARMLAB__LINK__FLEET_SECRET: ${SWARMLAB_FLEET_SECRET:-compose-sim-fleet-secret}
      SWARMLAB__STATION__DATA_ROOT: /var/lib/swarmlab/data
    volumes:
      - trials:/var/lib/swarmlab/data
    # The HTTP API stays on the container's loopback (no token needed); the health check runs
    # inside the container. Use the lab profile (with a token) to publish it.
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/api/v1/health"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    stop_grace_period: 5s
    networks: [swarm]

  robot-1:
    <<: *robot
    command: [robot-sim, --id, "1", --station, "station:7400", --x, "-0.5", --y, "-0.5"]
  robot-2:
    <<: *robot
    command: [robot-sim, --id, "2", --station, "station:7400", --x, "0.5", --y, "-0.5"]
  robot-3:
    <<: *robot
    command: [robot-sim, --id, "3", --station, "station:7400", --x, "0.5", --y, "0.5"]
  robot-4:
    <<: *robot
    command: [robot-sim, --id, "4", --station, "station:7400", --x, "-0.5", --y, "0.5"]

  station-lab:
    <<: *image
    profiles: [lab]
    command: [serve, /etc/swarmlab/lab.toml]
    environment:
      SWARMLAB__STATION__DATA_ROOT: /var/lib/swarmlab/data
      # The HTTP API is published beyond loopback, so it needs a bearer token.
      SWARMLAB__HTTP__TOKEN: ${SWARMLAB_API_TOKEN:?set SWARMLAB_API_TOKEN for the lab profile}
      SWARMLAB__LINK__FLEET_SECRET: ${SWARMLAB_FLEET_SECRET:?set SWARMLAB_FLEET_SECRET for the lab profile}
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
