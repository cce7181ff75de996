# Three locus-server instances, each with its own persistent volume for its store: a
# restarted pod comes back with its fields, robots and ball.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: locus
  namespace: locus
  labels:
    app.kubernetes.io/name: locus-server
spec:
  serviceName: locus-headless
  replicas: 3
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: locus-server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: locus-server
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 15
      containers:
        - name: locus-server
          image: locus-server:latest
          imagePullPolicy: IfNotPresent
          args:
            - --listen
            - 0.0.0.0:50051
            - --config
            - /etc/locus/locus.toml
            - --data-dir
            - /var/lib/locus
            # The monitor, /metrics and probes, for the proxy's monitor server block.
            - --http
            - 0.0.0.0:8080
          ports:
            - name: grpc
              containerPort: 50051
            - name: http
              containerPort: 8080
          env:
            - name: RUST_LOG
              value: info
          # The standard gRPC health service (grpc.health.v1) answers both probes;
          # it reports NOT_SERVING while the server shuts down.
          readinessProbe:
            grpc:
              port: 50051
              service: locus.v1.Localization
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 5
            periodSeconds: 10
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/locus
            - name: config
              mountPath: /etc/locus
              readOnly: true
      volumes:
        - name: config
          secret:
            secretName: locus-config
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
