# fltve-lab for a class larger than one machine's lab process: two lab containers behind HAProxy
# (deploy/haproxy.cfg, the configuration tests/test_deploy.py runs on loopback), on paper:
# this machine has no Docker, so this file is documented, not tested. Scale out by adding lab
# services and their `server` lines in deploy/haproxy.cfg (or run one service per host).
#
#   LAB_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') docker compose up -d
#   then open http://HOST:8080/?token=$LAB_TOKEN  (put TLS in front: see deploy/haproxy.cfg)
#
# Kubernetes, the same shape: a Deployment of N lab pods (the Dockerfile's image, command
# `fltve-lab serve --host 0.0.0.0 --port 8080 --token $(LAB_TOKEN) --allow-origin https://lab.example.org`,
# resources: 2 CPUs and ~800 MB per pod for 30 sessions) behind a Service, and an Ingress with
# cookie affinity (ingress-nginx: nginx.ingress.kubernetes.io/affinity: "cookie",
# affinity-mode: persistent, proxy-read-timeout: "3600" for the websockets). Session ids are
# valid only in the pod that minted them: the affinity cookie is what keeps a browser's tabs on
# their pod; a pod that restarts loses its sessions (the tabs start new ones).
services:
  lab1:
    build: .
    command: ["fltve-lab", "serve", "--host", "0.0.0.0", "--port", "8080", "--token", "${LAB_TOKEN:?set LAB_TOKEN}",
              "--allow-origin", "http://localhost:8080"]
    restart: unless-stopped
  lab2:
    build: .
    command: ["fltve-lab", "serve", "--host", "0.0.0.0", "--port", "8080", "--token", "${LAB_TOKEN:?set LAB_TOKEN}",
              "--allow-origin", "http://localhost:8080"]
    restart: unless-stopped
  proxy:
    image: haproxy:2.6
    volumes:
      - ./deploy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    environment:
      FLTVE_PROXY_BIND: ":8080"
      FLTVE_LAB_1: "lab1:8080"
      FLTVE_LAB_2: "lab2:8080"
    ports:
      - "8080:8080"
    depends_on: [lab1, lab2]
