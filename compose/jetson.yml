# The Jetson beside the head: router, actuation (servo boards), vision (camera).
# Needs compose/secrets/ from `morpheus deploy init` on the GPU server. Its router connects to the
# GPU server's router over mutual TLS (address baked into jetson-router.json5 by deploy init).
name: morpheus-jetson

x-service: &service
  build:
    context: ..
    dockerfile: compose/Dockerfile
    args: { EXTRAS: "actuation,vision" }
  image: morpheus-jetson:latest
  network_mode: host
  restart: unless-stopped
  volumes:
    - ./secrets:/secrets:ro
  depends_on: [router]

services:
  router:
    <<: *service
    depends_on: []
    command: ["router", "--zenoh-config", "/secrets/jetson-router.json5"]

  actuation:
    <<: *service
    # Real-time scheduling keeps the 50 Hz tick on time under load (measured: p99 jitter 11 ms
    # and 18 missed ticks in 60 s without it, 0.02 ms and none with it, on a loaded 2-core box).
    command: ["actuation", "--zenoh-config", "/secrets/actuation.json5",
              "--connect", "tcp/127.0.0.1:7447", "--set", "realtime_priority=10"]
    cap_add: [SYS_NICE]
    # The two Maestros of the default head (shared/robots/morpheus-33.toml): command ports.
    devices:
      - /dev/ttyACM0:/dev/ttyACM0
      - /dev/ttyACM2:/dev/ttyACM2

  vision:
    <<: *service
    command: ["vision", "--zenoh-config", "/secrets/vision.json5",
              "--connect", "tcp/127.0.0.1:7447", "--set", "source=device",
              "--set", "device=/dev/video0"]
    devices:
      - /dev/video0:/dev/video0
