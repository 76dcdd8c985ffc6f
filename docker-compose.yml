# cotransport on one machine: a Zenoh router, the planner with its HTTP API, the simulator,
# the predictor, pose workers (scalable), a recorder, the live view; the Fetch bridge with
# --profile robot.
#
#   mkdir -p -m 700 deploy/secrets && openssl rand -hex 24 > deploy/secrets/api_token
#   docker compose --parallel 1 build              # the shared stages once (podman-compose too)
#   docker compose up -d                           # API on http://127.0.0.1:8000
#   docker compose --profile robot up -d           # and the bridge to the real Fetch
#   docker compose down --remove-orphans
#
# No eclipse/zenoh image (no registry): add -f deploy/compose.python-router.yml, last.
# Every service is a Zenoh client of tcp/router:7447 (COTRANSPORT_ZENOH_CONNECT); docs/deploy.md
# has workers on other machines, TLS and upgrades. Settings come from the environment (.env);
# each service checks its own at start and refuses to run with a bad one.
#
# A service of the project is one block: `<<: *service`, its build target and image (and
# its own ports, volumes or limits); it inherits the rest below.

name: cotransport

x-build: &build
  context: .
  dockerfile: Dockerfile
  args:
    PYTHON_IMAGE: ${COTRANSPORT_PYTHON_IMAGE:-python:3.11-slim-bookworm}

x-zenoh-client: &zenoh-client
  COTRANSPORT_ZENOH_CONNECT: ${COTRANSPORT_ZENOH_CONNECT:-tcp/router:7447}
  COTRANSPORT_ZENOH_CONFIG: ${COTRANSPORT_ZENOH_CONFIG:-}
  MPLCONFIGDIR: /tmp/matplotlib

# Every container, the router's included: no privileges, a read-only root, bounded logs.
x-hardened: &hardened
  read_only: true
  tmpfs:
    - /tmp
  cap_drop: [ALL]
  security_opt: [no-new-privileges:true]
  logging:
    driver: json-file
    options: { max-size: 10m, max-file: "3" }

# Limits, by what a service holds: a worker's RSS peaks near 100 MiB; torch, MuJoCo and an
# experiment's batches of 400 robots need more. CPUs may not exceed the host's cores.
x-limits-small: &limits-small
  resources: { limits: { cpus: "1", memory: 512m } }
x-limits-large: &limits-large
  resources: { limits: { cpus: "2", memory: 3g } }

# What every project service shares: restarted when it dies, stopped by SIGTERM (the
# services close their Zenoh session and exit), healthchecked.
x-service: &service
  <<: *hardened
  restart: unless-stopped
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy
  environment: *zenoh-client
  healthcheck:
    test: ["CMD", "python", "-m", "cotransport.apps.entrypoint", "--health"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 20s
  deploy: *limits-small

services:
  router:
    <<: *hardened
    # The router release matching the eclipse-zenoh 1.10.2 Python package of the services.
    # Pin it by digest where it matters: eclipse/zenoh:1.10.2@sha256:... (docs/deploy.md).
    image: ${COTRANSPORT_ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    command: ["-c", "/etc/zenoh/router.json5"]
    # The images' user: the one uid every key of the deployment is made readable by.
    user: "10001:10001"
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      # Loopback by default: tools on this host only. Other machines: docs/deploy.md (TLS).
      - "${COTRANSPORT_ZENOH_PUBLISH:-127.0.0.1:7447}:7447"
    environment:
      RUST_LOG: ${COTRANSPORT_ZENOH_LOG:-info}
      # Read by the Python router (deploy/compose.python-router.yml) only; zenohd takes -c.
      COTRANSPORT_ZENOH_CONFIG: /etc/zenoh/router.json5
    healthcheck:
      # The REST plugin (router.json5) answers on the container's loopback only.
      test: ["CMD-SHELL", "wget -q -O /dev/null 'http://127.0.0.1:8000/@/*/router' || exit 1"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s
    restart: unless-stopped
    deploy: *limits-small

  planner:
    <<: *service
    build: { <<: *build, target: planner }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/planner:${COTRANSPORT_TAG:-latest}
    command: ["serve"]
    # The API's token as a file (not an environment variable, which `config` and
    # `inspect` print): bound off loopback, the planner refuses to start without it.
    secrets: [api_token]
    environment:
      <<: *zenoh-client
      COTRANSPORT_API_TOKEN_FILE: /run/secrets/api_token
      COTRANSPORT_HOST: 0.0.0.0
      COTRANSPORT_PORT: "8000"
      COTRANSPORT_DATA_DIR: /data/results
      COTRANSPORT_SIM_ROBOT: ${COTRANSPORT_ROBOT:-fetch0}
      COTRANSPORT_FETCH_ROBOT: ${COTRANSPORT_FETCH_ROBOT:-fetch}
      # one robot's step is scored in the planner when that is faster; false: by workers
      COTRANSPORT_LOCAL_CHOICE: ${COTRANSPORT_LOCAL_CHOICE:-true}
      # the names the API may be reached by (Host header; DNS rebinding): add yours
      COTRANSPORT_ALLOWED_HOSTS: ${COTRANSPORT_ALLOWED_HOSTS:-127.0.0.1,localhost,::1}
    ports:
      - "${COTRANSPORT_API_PUBLISH:-127.0.0.1:8000}:8000"
    volumes:
      - results:/data/results
    depends_on:
      router:
        condition: service_healthy
      sim:
        condition: service_healthy
      predictor:
        condition: service_healthy
    deploy: *limits-large

  pose_worker:
    <<: *service
    build: { <<: *build, target: pose_worker }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/pose_worker:${COTRANSPORT_TAG:-latest}
    # Each replica is its own worker (id: its container's host name); the planner splits
    # every step's candidates over the live ones. Scale with the variable (in .env), which
    # `down` reads too.
    deploy:
      <<: *limits-small
      mode: replicated
      replicas: ${COTRANSPORT_POSE_WORKERS:-2}

  predictor:
    <<: *service
    build: { <<: *build, target: predictor }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/predictor:${COTRANSPORT_TAG:-latest}
    deploy: *limits-large

  sim:
    <<: *service
    build: { <<: *build, target: sim }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/sim:${COTRANSPORT_TAG:-latest}
    deploy: *limits-large

  # More simulators for experiments (--profile sims): each replica owns the robot namespaces
  # of its id (its container's host name), and an experiment's batches spread over every
  # live simulator, the one above included. Scale with the variable (in .env).
  sim_replica:
    <<: *service
    build: { <<: *build, target: sim }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/sim:${COTRANSPORT_TAG:-latest}
    profiles: [sims]
    command: ["--id", "auto"]
    deploy:
      <<: *limits-large
      mode: replicated
      replicas: ${COTRANSPORT_SIM_REPLICAS:-2}

  recorder:
    <<: *service
    build: { <<: *build, target: recorder }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/recorder:${COTRANSPORT_TAG:-latest}
    # One file per container start, named by the start time: a restart never overwrites.
    entrypoint:
      - sh
      - -c
      - >-
        exec python -m cotransport.apps.entrypoint record --robot "$$COTRANSPORT_ROBOT"
        --out "/data/recordings/$$COTRANSPORT_ROBOT-$$(date -u +%Y%m%dT%H%M%SZ).mcap"
    environment:
      <<: *zenoh-client
      COTRANSPORT_ROBOT: ${COTRANSPORT_ROBOT:-fetch0}
    volumes:
      - recordings:/data/recordings

  # The live view: Foxglove connects to ws://127.0.0.1:8765, Lichtblick and Foxglove Studio
  # (the older subprotocol) to ws://127.0.0.1:8766 (README, "Watch a run"). The protocol has
  # no authentication: keep the ports on the host's loopback (an SSH tunnel from elsewhere).
  viz:
    <<: *service
    build: { <<: *build, target: viz }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/viz:${COTRANSPORT_TAG:-latest}
    command: ["--robot", "${COTRANSPORT_ROBOT:-fetch0}", "--host", "0.0.0.0", "--port", "8765",
              "--v1-port", "8766"]
    ports:
      - "${COTRANSPORT_VIZ_PUBLISH:-127.0.0.1:8765}:8765"
      - "${COTRANSPORT_VIZ_V1_PUBLISH:-127.0.0.1:8766}:8766"

  fetch_bridge:
    <<: *service
    profiles: [robot]
    build: { <<: *build, target: fetch_bridge }
    image: ${COTRANSPORT_IMAGE_PREFIX:-localhost/cotransport}/fetch_bridge:${COTRANSPORT_TAG:-latest}
    command: ["--robot", "${COTRANSPORT_FETCH_ROBOT:-fetch}"]
    # ROS 1 calls nodes back on addresses they announce: no NAT between the bridge and the
    # robot. On the host's network, the bridge reaches the router by its published port.
    network_mode: host
    environment:
      <<: *zenoh-client
      COTRANSPORT_ZENOH_CONNECT: ${COTRANSPORT_BRIDGE_ZENOH_CONNECT:-tcp/127.0.0.1:7447}
      ROS_MASTER_URI: ${ROS_MASTER_URI:-http://fetch:11311}
      ROS_IP: ${ROS_IP:-}
      ROS_HOME: /tmp/ros

secrets:
  api_token:
    # A file of one line (16+ characters), readable by uid 10001 inside the container: keep
    # it mode 0644 in a folder of mode 0700 (docs/deploy.md). git and the build ignore it.
    file: ${COTRANSPORT_SECRETS_DIR:-./deploy/secrets}/api_token

volumes:
  results:
  recordings:
