"""A real `ray up` of the shipped `cluster/local.yaml`, over SSH on loopback, and a POLISH run
submitted to the cluster it made, then `ray down`.

The cluster's machines are this one: an sshd of the test's own on 127.0.0.1 and 127.0.0.2
(port 2222, a throwaway host key and client key, only the user below allowed), reached through
Ray's ``auth.ssh_proxy_command`` so no system sshd or port 22 is involved. The nodes run as a
separate unix user (``ray``, home /home/ray as in the image) so the `ray stop` that `ray up` and
`ray down` run on a node stops that user's Ray processes only, never this session's.

What the generated config changes in the shipped file, and why: no ``docker`` section (the
machines are this one, which has the package installed); the FILL IN lines (addresses, user,
key); ports of the test's own and ``--temp-dir`` (beside the session's Ray instance); the
dashboard bound to loopback; the worker's start command without `ray stop` (on a machine shared
with the head, it would stop the head too).
"""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
USER = "ray"
SSH_PORT = 2222
PROXY = """\
import os, socket, sys, threading
s = socket.create_connection((sys.argv[1], int(sys.argv[2])))
def up():
    while True:
        b = os.read(0, 65536)
        if not b:
            s.shutdown(socket.SHUT_WR)
            return
        s.sendall(b)
threading.Thread(target=up, daemon=True).start()
while True:
    b = s.recv(65536)
    if not b:
        break
    os.write(1, b)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sh(args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, **kw)


def _node_user() -> pwd.struct_passwd:
    try:
        return pwd.getpwnam(USER)
    except KeyError:
        out = _sh(["useradd", "--create-home", "--home-dir", f"/home/{USER}", "--shell",
                   "/bin/bash", USER])
        assert out.returncode == 0, out.stderr
        # no password, but not locked either: sshd refuses a locked account even a key login
        _sh(["usermod", "-p", "*", USER], check=True)
        return pwd.getpwnam(USER)


def _node_env(where: Path, user: pwd.struct_passwd) -> Path:
    """This session's packages for the node user, who may not be able to run this
    interpreter (e.g. one under /root): a venv of the system's Python of the same version
    whose site-packages adds this environment's, and this environment's console scripts.
    Returns its bin directory, which the user's login shell puts first on PATH."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    base = shutil.which(version, path="/usr/bin:/usr/local/bin") or sys.executable
    env = where / "node-env"
    _sh([base, "-m", "venv", "--without-pip", str(env)], check=True)
    ours = next(p for p in map(Path, sys.path) if p.name == "site-packages" and
                str(p).startswith(sys.prefix))
    (env / "lib" / version / "site-packages" / "polish_dist_test.pth").write_text(
        f"import site; site.addsitedir({str(ours)!r})\n")
    for script in ("ray", "polish-dist"):
        text = (Path(sys.executable).parent / script).read_text().split("\n", 1)[1]
        (env / "bin" / script).write_text(f"#!{env / 'bin' / 'python'}\n{text}")
        (env / "bin" / script).chmod(0o755)
    home = Path(user.pw_dir)
    line = f'export PATH="{env / "bin"}:$PATH"  # polish-dist test_ray_up\n'
    for name in (".profile", ".bashrc"):  # ray runs `bash --login -c -i`
        path = home / name
        kept = [x for x in (path.read_text().splitlines(True) if path.is_file() else [])
                if "# polish-dist test_ray_up" not in x]
        path.write_text(line + "".join(kept))
        os.chown(path, user.pw_uid, user.pw_gid)
    check = _sh(["su", "-", USER, "-c", "python -c 'import polish_dist, ray' && which ray"])
    assert check.returncode == 0, f"the node user's environment: {check.stderr[-500:]}"
    return env / "bin"


@pytest.fixture
def loopback_sshd(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("needs root: it adds a user and starts an sshd")
    sshd = shutil.which("sshd") or "/usr/sbin/sshd"
    if not Path(sshd).is_file() or not shutil.which("rsync"):
        pytest.fail("needs openssh-server and rsync (.ci/run installs them)")
    user = _node_user()
    # A directory the node user can read: sshd reads the authorized key as the user, the
    # nodes run the environment in it; the private keys stay 0600 (root's `ray up` uses them).
    keys = Path(tempfile.mkdtemp(prefix="/tmp/rayup"))
    keys.chmod(0o755)
    _node_env(keys, user)
    _sh(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(keys / "host")], check=True)
    _sh(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(keys / "client")], check=True)
    shutil.copy(keys / "client.pub", keys / "authorized_keys")
    (keys / "proxy.py").write_text(PROXY)
    config = keys / "sshd_config"
    config.write_text("\n".join([
        f"ListenAddress 127.0.0.1:{SSH_PORT}", f"ListenAddress 127.0.0.2:{SSH_PORT}",
        f"HostKey {keys / 'host'}", f"PidFile {keys / 'sshd.pid'}",
        f"AuthorizedKeysFile {keys / 'authorized_keys'}", f"AllowUsers {USER}",
        "PasswordAuthentication no", "KbdInteractiveAuthentication no", "UsePAM no",
        "StrictModes no", "PermitRootLogin no", ""]))
    Path("/run/sshd").mkdir(exist_ok=True)  # sshd's privilege separation directory
    proc = subprocess.Popen([sshd, "-D", "-e", "-f", str(config)], stdout=subprocess.DEVNULL,
                            stderr=open(keys / "sshd.log", "w"), start_new_session=True)
    try:
        deadline = time.time() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", SSH_PORT), timeout=1).close()
                break
            except OSError:
                if proc.poll() is not None or time.time() > deadline:
                    pytest.fail(f"sshd did not start: {(keys / 'sshd.log').read_text()[-500:]}")
                time.sleep(0.2)
        proxy = f"{sys.executable} {keys / 'proxy.py'} %h {SSH_PORT}"
        login = _sh(["ssh", "-i", str(keys / "client"), "-o", f"ProxyCommand={proxy}",
                     "-o", "StrictHostKeyChecking=no", "-o", "UserKnownHostsFile=/dev/null",
                     "-o", "BatchMode=yes", f"{USER}@127.0.0.1", "which ray"], timeout=30)
        assert login.returncode == 0, (login.stderr + (keys / "sshd.log").read_text())[-2000:]
        yield {"user": user, "keys": keys,
               "proxy": proxy}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)
        shutil.rmtree(keys, ignore_errors=True)


def loopback_config(ssh: dict, workers: list[str], ports: dict, head_cpus: int = 0) -> dict:
    """``cluster/local.yaml`` with what a loopback cluster needs changed (module docstring)."""
    cfg = yaml.safe_load((ROOT / "cluster" / "local.yaml").read_text())
    cfg.pop("docker")
    cfg["cluster_name"] = f"polish-dist-test-{os.getpid()}"
    cfg["provider"].update(head_ip="127.0.0.1", worker_ips=workers)
    cfg["auth"] = {"ssh_user": USER, "ssh_private_key": str(ssh["keys"] / "client"),
                   "ssh_proxy_command": ssh["proxy"]}
    cfg["min_workers"] = cfg["max_workers"] = len(workers)
    temp = f"/tmp/ray_{USER}_{os.getpid()}"
    cfg["head_start_ray_commands"] = [
        "ray stop",
        f"ray start --head --port={ports['gcs']} --num-cpus={head_cpus} --node-ip-address=127.0.0.1 "
        f"--autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=127.0.0.1 "
        f"--dashboard-port={ports['dashboard']} --ray-client-server-port={ports['client']} "
        f"--dashboard-agent-listen-port={ports['agent']} "
        f"--temp-dir={temp}"]
    # the shipped worker command, less `ray stop`, on the worker's loopback address
    shipped = cfg["worker_start_ray_commands"][-1]
    assert shipped.startswith("ray start --address=$RAY_HEAD_IP:6379"), shipped
    cfg["worker_start_ray_commands"] = [
        shipped.replace("6379", str(ports["gcs"])).replace("--num-cpus=16", "--num-cpus=2")
        + " --node-ip-address=127.0.0.2"]
    return cfg


@pytest.mark.slow
def test_ray_up_of_the_shipped_local_config_runs_polish_dist(loopback_sshd, tmp_path):
    ssh = loopback_sshd
    bindir = Path(sys.executable).parent
    # ports of its own: the session's Ray instance holds Ray's defaults (the dashboard
    # agent's 52365 among them, without which a head takes no jobs)
    ports = {k: _free_port() for k in ("gcs", "dashboard", "client", "agent")}
    cfg = loopback_config(ssh, [], ports, head_cpus=2)
    path = tmp_path / "loopback.yaml"
    path.write_text(yaml.safe_dump(cfg))
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["PATH"] = f"{bindir}:{env['PATH']}"
    ray = str(bindir / "ray")
    up = _sh([ray, "up", "-y", "--no-config-cache", str(path)], env=env, timeout=300, cwd=ROOT)
    try:
        assert up.returncode == 0, (up.stdout + up.stderr)[-3000:]
        address = f"http://127.0.0.1:{ports['dashboard']}"
        deadline = time.time() + 90  # `ray up` returns before the head's job agent is up
        while _sh([ray, "job", "list", "--address", address], env=env, cwd=ROOT).returncode:
            assert time.time() < deadline, "the head's job server did not come up"
            time.sleep(2)
        logdir = f"/home/{USER}/runs/smoke-{os.getpid()}"
        # the job's working directory: what the repository ships, in a copy nothing writes to
        # while it is packaged (the package's hash is taken twice)
        workdir = tmp_path / "job"
        for part in ("polish_dist", "configs", "policies"):
            shutil.copytree(ROOT / part, workdir / part,
                            ignore=shutil.ignore_patterns("__pycache__"))
        job = _sh([ray, "job", "submit", "--address", address, "--working-dir", str(workdir),
                   "--", "polish-dist", "run", "--config", "configs/smoke.yaml",
                   "--set", "algo.iterations=2", "--logdir", logdir],
                  env=env, timeout=300, cwd=ROOT)
        logs = job.stdout + job.stderr
        assert job.returncode == 0, logs[-3000:]
        assert "final: iteration 2, eval return" in logs, logs[-3000:]
        assert (Path(logdir) / "checkpoints" / "LATEST").is_file()
    finally:
        down = _sh([ray, "down", "-y", str(path)], env=env, timeout=300, cwd=ROOT)
        assert down.returncode == 0, (down.stdout + down.stderr)[-3000:]
