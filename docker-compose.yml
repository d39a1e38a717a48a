# rlnav as separate containers over one Zenoh router. `docker compose up` runs the simulator stack;
# a real robot instead of the sim (the planner should then get `--profile turtlebot3_burger`):
#   ROS 2: docker compose --profile bridge up router planner bridge-ros2
#   ROS 1: docker compose --profile bridge-ros1 up router planner bridge-ros1   (docs/bridges.md)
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
    # loads the trainer's weights as they are published (rlnav/trainer/weights)
    command: ["planner", "--planner", "dqn", "--robot", "robot0"]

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

  bridge-ros1:
    <<: *rlnav
    profiles: ["bridge-ros1"]
    image: rlnav-ros1:latest
    build:
      context: .
      dockerfile_inline: |
        FROM rlnav:latest
        USER root
        RUN apt-get update && apt-get install -y --no-install-recommends ros-core python3-rospy \
            python3-std-msgs python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs \
            python3-venv && rm -rf /var/lib/apt/lists/*
        RUN python -m services.bridges.rosenv && chown -R rlnav /app/.venv-ros
        USER rlnav
    network_mode: host               # ROS 1 nodes connect to each other directly
    environment:
      RLNAV_CONNECT: tcp/127.0.0.1:7447
      ROS_MASTER_URI: http://turtlebot:11311
      ROS_IP: 192.0.2.10             # this machine's address as the robot sees it
    command: ["bridge", "ros1", "--robot", "robot0", "--profile", "turtlebot3_burger"]

volumes:
  rlnav-data: {}
