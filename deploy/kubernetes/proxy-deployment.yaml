# nginx routing every field to its instance by the x-locus-field key. Its config is
# deploy/nginx/locus.conf with the Kubernetes upstream list and listen address
# (deploy/kubernetes/proxy/), assembled by the configMapGenerator in
# deploy/kustomization.yaml.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: locus-proxy
  namespace: locus
  labels:
    app.kubernetes.io/name: locus-proxy
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: locus-proxy
  template:
    metadata:
      labels:
        app.kubernetes.io/name: locus-proxy
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 101
        runAsGroup: 101
      containers:
        - name: nginx
          image: nginx:1.27
          command: ["nginx", "-g", "daemon off;", "-p", "/tmp/nginx", "-c", "/etc/locus-proxy/locus.conf"]
          ports:
            - name: grpc
              containerPort: 50050
            - name: monitor
              containerPort: 8080
          readinessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: grpc
            periodSeconds: 10
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: proxy-config
              mountPath: /etc/locus-proxy
              readOnly: true
            - name: scratch
              mountPath: /tmp/nginx
      volumes:
        - name: proxy-config
          configMap:
            name: locus-proxy
        - name: scratch
          emptyDir: {}
