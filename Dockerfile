# The fltve-lab web lab: `docker build -t fltve-lab . && docker run -p 8080:8080 fltve-lab`,
# then open http://localhost:8080/. The lab binds 0.0.0.0 inside the container only because
# this file says so; `fltve-lab serve` alone binds 127.0.0.1.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY fltve_lab ./fltve_lab
RUN pip install . && rm -rf /src

# Run unprivileged; numba caches its compiled kernels in the user's home.
RUN useradd --create-home --uid 1000 lab
USER lab
WORKDIR /home/lab
ENV NUMBA_CACHE_DIR=/home/lab/.cache/numba
# Compile the fast controller kernels now, so the first Play does not wait for numba.
RUN python -c "from fltve_lab.run.config import RunConfig; from fltve_lab.run.simulate import simulate; [simulate(RunConfig(algorithm=a, duration=0.05)) for a in ('fltve', 'conventional')]"

EXPOSE 8080
CMD ["fltve-lab", "serve", "--host", "0.0.0.0", "--port", "8080"]
