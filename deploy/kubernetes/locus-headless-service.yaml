# Gives every StatefulSet pod a stable DNS name (locus-0.locus-headless.locus.svc…)
# for the proxy's upstream list and for `locus fields --cluster
# locus-headless.locus.svc.cluster.local:50051` (one address per pod).
apiVersion: v1
kind: Service
metadata:
  name: locus-headless
  namespace: locus
  labels:
    app.kubernetes.io/name: locus-server
spec:
  clusterIP: None
  # Published before ready, so nginx can resolve every pod when it starts.
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: locus-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: http
      port: 8080
      targetPort: http
