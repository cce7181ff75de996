# The servers' config. It holds token hashes (README "Security on a LAN"), so it is a
# Secret; replace the example before applying.
apiVersion: v1
kind: Secret
metadata:
  name: locus-config
  namespace: locus
type: Opaque
stringData:
  locus.toml: |
    # deploy/cluster.toml: no field at start (fields are created through the proxy).
    # Every parameter and its default: etc/default.toml.
    fields = []
    # Tokens (locus-server hash-token < TOKEN_FILE prints a hash). Without any the
    # server refuses to listen on 0.0.0.0 unless allow_unauthenticated; replace this
    # with [[auth.tokens]] entries before exposing the proxy's Service.
    [auth]
    allow_unauthenticated = true
