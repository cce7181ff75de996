# kubectl apply -k deploy/   (builds the proxy's ConfigMap from deploy/nginx/locus.conf)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: locus
resources:
  - kubernetes/namespace.yaml
  - kubernetes/locus-config.yaml
  - kubernetes/locus-headless-service.yaml
  - kubernetes/locus-statefulset.yaml
  - kubernetes/proxy-deployment.yaml
  - kubernetes/proxy-service.yaml
configMapGenerator:
  - name: locus-proxy
    files:
      - nginx/locus.conf
      - locus-servers.conf=kubernetes/proxy/locus-servers.conf
      - locus-listen.conf=kubernetes/proxy/locus-listen.conf
      - locus-monitor-servers.conf=kubernetes/proxy/locus-monitor-servers.conf
      - locus-monitor-listen.conf=kubernetes/proxy/locus-monitor-listen.conf
generatorOptions:
  disableNameSuffixHash: true
