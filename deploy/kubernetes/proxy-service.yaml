# Where robots connect: every call goes through the proxy.
apiVersion: v1
kind: Service
metadata:
  name: locus
  namespace: locus
spec:
  type: LoadBalancer
  selector:
    app.kubernetes.io/name: locus-proxy
  ports:
    - name: grpc
      port: 50050
      targetPort: grpc
    # The web monitor of all instances (behind the instances' tokens).
    - name: monitor
      port: 8080
      targetPort: monitor
