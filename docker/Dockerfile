# polish-dist on Ray's CPU image: what every node of a `ray up` cluster runs.
#   docker build -f docker/Dockerfile -t polish-dist:0.1.0 .
# The base tag's Ray version must equal pyproject.toml's pin (a test checks it).
FROM rayproject/ray:2.61.0-py311-cpu

# MuJoCo renders headless through OSMesa when asked to (training never renders); a C compiler
# builds the search's kernel (polish_dist/algorithm/_native.c). The base image fixes the Ubuntu
# release, so these follow its security updates rather than a pin.
# uid 0 is root; uid 1000 is the image's "ray" user.
USER 0
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libosmesa6 libgl1 gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
USER 1000

ENV MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa \
    OMP_NUM_THREADS=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /home/ray/polish-dist

# Dependencies first (a layer that survives code changes): torch's CPU build, then the pins.
COPY --chown=1000:100 docker/requirements.txt docker/requirements.txt
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install -r docker/requirements.txt

# The package itself; configs travel with it so `--config configs/...` works on every node.
COPY --chown=1000:100 pyproject.toml README.md ./
COPY --chown=1000:100 polish_dist polish_dist
COPY --chown=1000:100 configs configs
RUN pip install --no-deps . \
    && python -c "import polish_dist, mujoco, gymnasium; gymnasium.make('Hopper-v5').reset(seed=0)" \
    && python -c "from polish_dist.algorithm import native; assert native.enabled(), 'no C kernel'"

# Nothing is downloaded at run time: the initial policy is pretrained (`polish-dist pretrain`)
# or mounted, and MuJoCo's models ship inside gymnasium.
CMD ["polish-dist", "--help"]
