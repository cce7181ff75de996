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
