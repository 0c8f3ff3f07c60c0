# The daemon on a lab network: both sockets on every interface, with CURVE authentication and roles
# (docs/protocol.md, "Authentication"; README, "On a lab network"). Everything else as in default.yaml.
# The key files are read at start-up from /etc/mrairc/keys (the Dockerfile's mount point):
#   mrairc-rt keys --dir keys server                   # the daemon's pair
#   mrairc-rt keys --dir keys --role operator alice    # keys/operators/alice.key (+ alice.key_secret for alice)
#   mrairc-rt keys --dir keys --role observer scope    # keys/observers/scope.key
# and give each client its NAME.key_secret and server.key.
zmq:
  command_endpoint: tcp://0.0.0.0:5555
  telemetry_endpoint: tcp://0.0.0.0:5556
  auth:
    enabled: true
    server_secret_file: /etc/mrairc/keys/server.key_secret
    operators_dir: /etc/mrairc/keys/operators
    observers_dir: /etc/mrairc/keys/observers
    lease_s: 30
