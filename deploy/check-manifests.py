#!/usr/bin/env python3
"""Checks the deployment files without a cluster or a Docker daemon.

- every Kubernetes manifest against the API schema (kubernetes-validate, strict: an
  unknown or misspelled key fails), and the kustomization's files exist;
- the StatefulSet, its headless Service and the proxy's upstream list agree (one
  `server` line per replica, by the pods' stable DNS names);
- the Dockerfile parses (dockerfile-parse), is multi-stage, runs as a non-root user,
  has a health check, and copies only files that exist;
- the systemd unit parses and starts the server with a config path.

pip install kubernetes-validate dockerfile-parse pyyaml  (scripts/test.sh does it)
"""

import configparser
import os
import re
import sys

import kubernetes_validate
import yaml
from dockerfile_parse import DockerfileParser

DEPLOY = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(DEPLOY)
KUBERNETES_VERSION = "1.30"
failures = []


def check(ok, message):
    if not ok:
        failures.append(message)
    return ok


def load(path):
    with open(path) as f:
        return [d for d in yaml.safe_load_all(f) if d]


# Kubernetes: schema of every resource the kustomization lists.
kustomization = load(os.path.join(DEPLOY, "kustomization.yaml"))[0]
docs = {}
for rel in kustomization["resources"]:
    path = os.path.join(DEPLOY, rel)
    for doc in load(path):
        try:
            kubernetes_validate.validate(doc, KUBERNETES_VERSION, strict=True)
        except kubernetes_validate.ValidationError as e:
            check(False, f"{rel}: {e.message} at {'.'.join(map(str, e.path))}")
        docs[(doc["kind"], doc["metadata"]["name"])] = doc
        print(f"ok  {rel}: {doc['kind']}/{doc['metadata']['name']}")
for gen in kustomization.get("configMapGenerator", []):
    for entry in gen["files"]:
        src = entry.split("=", 1)[-1]
        check(os.path.isfile(os.path.join(DEPLOY, src)), f"kustomization: {src} does not exist")

# The proxy's upstream list names every replica of the StatefulSet.
sts = docs[("StatefulSet", "locus")]
svc = docs[("Service", sts["spec"]["serviceName"])]
namespace = sts["metadata"]["namespace"]
check(svc["spec"].get("clusterIP") == "None", "the StatefulSet's service is not headless")
check(svc["spec"].get("publishNotReadyAddresses") is True,
      "the headless service must publish not-ready pods (nginx resolves them at start)")
with open(os.path.join(DEPLOY, "kubernetes/proxy/locus-servers.conf")) as f:
    upstreams = re.findall(r"^\s*server\s+(\S+)", f.read(), re.M)
grpc_port = next(p["containerPort"] for p in sts["spec"]["template"]["spec"]["containers"][0]["ports"]
                 if p["name"] == "grpc")
expected = [f"{sts['metadata']['name']}-{i}.{svc['metadata']['name']}.{namespace}.svc.cluster.local:{grpc_port}"
            for i in range(sts["spec"]["replicas"])]
check(upstreams == expected, f"proxy upstreams {upstreams} != the StatefulSet's pods {expected}")
print(f"ok  proxy upstreams = {len(expected)} StatefulSet pods")
# The monitor's instance list: the same pods at their HTTP port, in the same order.
with open(os.path.join(DEPLOY, "kubernetes/proxy/locus-monitor-servers.conf")) as f:
    monitor = f.read()
http_port = next((p["containerPort"] for p in sts["spec"]["template"]["spec"]["containers"][0]["ports"]
                  if p["name"] == "http"), None)
monitor_expected = [e.rsplit(":", 1)[0] + f":{http_port}" for e in expected]
check(re.findall(r"^\s*server\s+(\S+)", monitor, re.M)[: len(expected)] == monitor_expected,
      f"the proxy's monitor upstreams are not the StatefulSet's pods at their http port {monitor_expected}")
check(monitor.count('include virtual="/_instance/') == len(expected),
      "the proxy's monitor listing does not ask every pod")
print(f"ok  proxy monitor upstreams = {len(expected)} StatefulSet pods")

# Dockerfile.
dockerfile = DockerfileParser(path=os.path.join(DEPLOY, "Dockerfile"))
instructions = dockerfile.structure
froms = [i for i in instructions if i["instruction"] == "FROM"]
check(len(froms) >= 2, "the Dockerfile is not multi-stage")
final = [i for i in instructions if i["startline"] > froms[-1]["startline"]]
users = [i["value"].split(":")[0] for i in final if i["instruction"] == "USER"]
check(users and users[-1] not in ("root", "0"), f"the runtime stage runs as {users or 'root'}")
check(any(i["instruction"] == "HEALTHCHECK" for i in final), "the runtime stage has no HEALTHCHECK")
for i in instructions:
    if i["instruction"] == "COPY" and "--from" not in i["value"]:
        *sources, _dest = i["value"].split()
        for src in sources:
            check(src == "." or os.path.exists(os.path.join(ROOT, src)),
                  f"Dockerfile line {i['startline'] + 1}: COPY {src}: no such file")
entry = [i["value"] for i in final if i["instruction"] == "ENTRYPOINT"]
check(entry and "locus-server" in entry[-1], "the Dockerfile does not start locus-server")
print(f"ok  Dockerfile: {len(froms)} stages, USER {users[-1] if users else '?'}")

# systemd unit.
unit = configparser.ConfigParser(strict=False, interpolation=None)
unit.optionxform = str
unit.read(os.path.join(DEPLOY, "systemd/locus-server.service"))
for section in ("Unit", "Service", "Install"):
    check(unit.has_section(section), f"systemd unit: no [{section}]")
exec_start = unit.get("Service", "ExecStart", fallback="")
check("locus-server" in exec_start and "--config" in exec_start,
      f"systemd unit: ExecStart {exec_start!r} does not run locus-server with a config")
print("ok  systemd unit")

if failures:
    print("\n".join(f"FAIL {f}" for f in failures), file=sys.stderr)
    sys.exit(1)
print("deploy files: all checks passed")
