# The GPU server: router, audio2bs, inverse, recorder.
# Before the first start: `morpheus deploy init --gpu-host <this server's address>` (writes
# compose/secrets/), and copy compose/secrets/ to the Jetson.
# Host networking keeps the endpoints explicit: the router listens on tcp/0.0.0.0:7447 for this
# host's services and on tls/<gpu-host>:7448 for the Jetson's router. Multicast scouting is off.
name: morpheus-gpu

x-service: &service
  build:
    context: ..
    dockerfile: compose/Dockerfile
    args: { EXTRAS: "audio2bs,inverse" }
  image: morpheus-gpu:latest
  network_mode: host
  restart: unless-stopped
  volumes:
    - ./secrets:/secrets:ro
  depends_on: [router]

services:
  router:
    <<: *service
    depends_on: []
    command: ["router", "--zenoh-config", "/secrets/gpu-router.json5"]

  audio2bs:
    <<: *service
    command: ["audio2bs", "--zenoh-config", "/secrets/audio2bs.json5",
              "--connect", "tcp/127.0.0.1:7447"]
    deploy:
      resources:
        reservations:
          devices: [{ driver: nvidia, count: 1, capabilities: [gpu] }]

  inverse:
    <<: *service
    command: ["inverse", "--zenoh-config", "/secrets/inverse.json5",
              "--connect", "tcp/127.0.0.1:7447"]
    deploy:
      resources:
        reservations:
          devices: [{ driver: nvidia, count: 1, capabilities: [gpu] }]

  recorder:
    <<: *service
    command: ["record", "--zenoh-config", "/secrets/recorder.json5",
              "--connect", "tcp/127.0.0.1:7447", "--output", "/recordings/session.mcap",
              "--split-seconds", "600"]
    volumes:
      - ./secrets:/secrets:ro
      - ./recordings:/recordings
