# rlnav as separate containers over one Zenoh router. `docker compose up` runs the simulator stack;
# `docker compose --profile bridge up router planner bridge-ros2` drives a real ROS 2 robot instead.
x-rlnav: &rlnav
  build: {context: ., dockerfile: docker/Dockerfile}
  image: rlnav:latest
  restart: unless-stopped
  environment:
    RLNAV_CONNECT: tcp/router:7447
  depends_on: [router]

services:
  router:
    <<: *rlnav
    depends_on: []
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["127.0.0.1:7447:7447"]

  sim:
    <<: *rlnav
    command: ["sim", "--scenario", "scn1a,scn1b,scn1c,scn2,scn3,scn4", "--robot", "robot0"]

  planner:
    <<: *rlnav
    command: ["planner", "--planner", "dqn", "--robot", "robot0", "--follow-weights"]

  trainer:
    <<: *rlnav
    command: ["trainer", "--agent", "dqn", "--checkpoint-dir", "/data/trainer"]
    volumes: ["rlnav-data:/data"]

  worker:
    <<: *rlnav
    command: ["worker", "--robot", "worker0"]

  dashboard:
    <<: *rlnav
    command: ["dashboard", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/dashboard.sqlite"]
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["rlnav-data:/data"]

  bridge-ros2:
    <<: *rlnav
    profiles: ["bridge"]
    command: ["bridge", "ros2", "--robot", "robot0"]

volumes:
  rlnav-data: {}
