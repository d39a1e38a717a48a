# rlnav as separate containers over one Zenoh router (README, Compose). Before the first start, the
# dashboard's token (a secret file; uid 1000 is the image's user):
#   mkdir -p secrets && (umask 077; openssl rand -base64 32 > secrets/dashboard_token)
# Then `docker compose up` runs the simulator stack (dashboard on http://127.0.0.1:8000).
# A real robot instead of the sim (the planner with the real Burger's limits, turtlebot3_burger):
#   ROS 2: docker compose --profile bridge up bridge-ros2
#   ROS 1: ROS_MASTER_URI=http://turtlebot:11311 ROS_IP=<this host> docker compose --profile bridge-ros1 up bridge-ros1
# Robots and remote services over TLS (certificates in ./tls, deploy/zenoh/make-certs.sh):
#   docker compose --profile robots up -d router-robots
# Its access control names robot0 and robot1; for N robots, their certificates and the config:
#   deploy/zenoh/make-certs.sh --robots N tls HOST router; rlnav acl --robots N --out deploy/zenoh/router.json5
# A second simulated robot (robot1, its own sim and planner) on the same router:
#   docker compose --profile fleet up -d

x-connect: &connect
  RLNAV_CONNECT: tcp/router:7447

x-after-router: &after-router
  router: {condition: service_healthy}

# every service runs the one image that the router's service builds
x-rlnav: &rlnav
  image: rlnav:latest
  pull_policy: never
  restart: unless-stopped
  environment: *connect
  depends_on: *after-router

services:
  router:
    <<: *rlnav
    build: {context: ., dockerfile: docker/Dockerfile, target: rlnav}
    pull_policy: build
    depends_on: {}
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["127.0.0.1:7447:7447"]   # the host's own tools and the ROS 1 bridge (host network)
    healthcheck:
      test: ["CMD", "python", "-m", "rlnav.health", "tcp/127.0.0.1:7447"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  # the endpoint for robots and remote services: TLS with mutual authentication and the access control
  # of deploy/zenoh/router.json5, linked to the router above
  router-robots:
    <<: *rlnav
    profiles: ["robots", "bridge"]
    environment:
      RLNAV_ZENOH_CONFIG: deploy/zenoh/router.json5
    command: ["router", "--listen", "tls/0.0.0.0:7448", "--connect", "tcp/router:7447"]
    ports: ["7448:7448"]
    volumes:
      - ./deploy/zenoh/router.json5:/app/deploy/zenoh/router.json5:ro
      - ./tls:/app/tls:ro
    healthcheck:
      test: ["CMD", "python", "-m", "rlnav.health", "tls/127.0.0.1:7448"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  sim:
    <<: *rlnav
    command: ["sim", "--scenario", "scn1a,scn1b,scn1c,scn2,scn3,scn4", "--robot", "robot0"]

  # the trainer's best model lands in the models volume and the planner starts from it; while they
  # both run, the planner also takes each weight publication (rlnav/trainer/weights)
  planner:
    <<: *rlnav
    command: ["planner", "--planner", "dqn", "--robot", "robot0", "--model", "/models/dqn.rlnav"]
    volumes: ["rlnav-models:/models:ro"]

  # more robots on the one router, as `rlnav up --robots N` runs them on one machine: the fleet profile
  # adds robot1; for robot<k>, copy these two services with robot<k> in their names and commands (a
  # robot's keys are rlnav/<robot>/...; the dashboard finds every robot on the bus)
  sim-robot1:
    <<: *rlnav
    profiles: ["fleet"]
    command: ["sim", "--scenario", "scn1b,scn1c,scn2,scn3,scn4,scn1a", "--robot", "robot1"]

  planner-robot1:
    <<: *rlnav
    profiles: ["fleet"]
    command: ["planner", "--planner", "dqn", "--robot", "robot1", "--model", "/models/dqn.rlnav"]
    volumes: ["rlnav-models:/models:ro"]

  trainer:
    <<: *rlnav
    command: ["trainer", "--agent", "dqn", "--checkpoint-dir", "/data/trainer", "--out", "/models/dqn.rlnav"]
    volumes: ["rlnav-data:/data", "rlnav-models:/models"]

  worker:
    <<: *rlnav
    command: ["worker", "--robot", "worker0"]

  dashboard:
    <<: *rlnav
    environment:
      <<: *connect
      RLNAV_DASHBOARD_TOKEN_FILE: /run/secrets/dashboard_token
    command: ["dashboard", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/dashboard.sqlite"]
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["rlnav-data:/data"]
    secrets: [dashboard_token]
    healthcheck:
      test: ["CMD", "python", "-m", "rlnav.health", "http://127.0.0.1:8000/api/health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  # the planner for a real robot: the real Burger's limits, the learned actions scaled onto them
  planner-burger:
    <<: *rlnav
    profiles: ["bridge", "bridge-ros1"]
    command: ["planner", "--planner", "dqn", "--robot", "robot0", "--model", "/models/dqn.rlnav",
              "--profile", "turtlebot3_burger"]
    volumes: ["rlnav-models:/models:ro"]

  bridge-ros2:
    <<: *rlnav
    profiles: ["bridge"]
    depends_on:
      <<: *after-router
      planner-burger: {condition: service_started}
    command: ["bridge", "ros2", "--robot", "robot0", "--profile", "turtlebot3_burger"]

  bridge-ros1:
    <<: *rlnav
    profiles: ["bridge-ros1"]
    image: rlnav-ros1:latest
    build: {context: ., dockerfile: docker/Dockerfile, target: ros1}
    pull_policy: build
    depends_on:
      <<: *after-router
      planner-burger: {condition: service_started}
    network_mode: host               # ROS 1 nodes connect to each other directly
    environment:
      RLNAV_CONNECT: tcp/127.0.0.1:7447
      ROS_MASTER_URI: ${ROS_MASTER_URI:-http://turtlebot:11311}
      ROS_IP: ${ROS_IP:-}            # this machine's address as the robot sees it
    command: ["bridge", "ros1", "--robot", "robot0", "--profile", "turtlebot3_burger"]

volumes:
  rlnav-data: {}
  rlnav-models: {}

secrets:
  dashboard_token:
    file: ./secrets/dashboard_token
