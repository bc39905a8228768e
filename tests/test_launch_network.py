"""Local runs answer on loopback only (launch/netns.py), measured from outside."""

import os
import re
import socket
import subprocess
import sys
import time

import pytest

from launch import netns

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_PORT = re.compile(r'(?:Courier server on port|Started replay server on port)'
                   r' (\d+)')


@pytest.fixture(scope='module')
def dataset(tiny_dataset):
  return tiny_dataset


def _sweep(dataset, workdir, *extra, **kwargs):
  return [sys.executable, '-m', 'launch.sweep', f'--dataset={dataset}',
          f'--workdir={workdir}', '--grid=tiny', '--gt_episodes=1',
          '--verbose', *extra]


def _listening_ports():
  """TCP ports listening in this (the host's) network namespace."""
  out = subprocess.run(['ss', '-Hltn'], capture_output=True, text=True,
                       check=True).stdout
  return {int(line.split()[3].rsplit(':', 1)[1]) for line in out.splitlines()}


def _connectable(port):
  with socket.socket() as s:
    s.settimeout(1.0)
    return s.connect_ex(('127.0.0.1', port)) == 0


def _ports_while_running(dataset, workdir, *extra):
  """Runs a tiny sweep; returns (the nodes' ports, listening, connectable)."""
  proc = subprocess.Popen(_sweep(dataset, workdir, *extra), cwd=_ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)
  ports, deadline = set(), time.time() + 300
  logs = os.path.join(workdir, 'logs')
  while time.time() < deadline and proc.poll() is None:
    found = set()
    for group in ('dataset', 'coordinator', 'learner', 'fqe', 'actor'):
      try:
        with open(os.path.join(logs, group, '0')) as f:
          found |= {int(p) for p in _PORT.findall(f.read())}
      except OSError:
        pass
    if len(found) >= 5:  # the Reverb server and four Courier servers
      ports = found
      break
    time.sleep(0.5)
  listening = _listening_ports() & ports
  connectable = {p for p in ports if _connectable(p)}
  out, _ = proc.communicate(timeout=400)
  assert proc.returncode == 0, out[-3000:]
  assert len(ports) >= 5, out[-3000:]
  return ports, listening, connectable, out


@pytest.mark.slow
@pytest.mark.skipif(netns.isolation_error() is not None,
                    reason='this kernel refuses user network namespaces')
def test_by_default_no_port_of_the_run_is_reachable_from_outside(dataset,
                                                                tmp_path):
  _, listening, connectable, out = _ports_while_running(
      dataset, str(tmp_path / 'work'))
  assert listening == set() and connectable == set()
  assert 'exposed' not in out


@pytest.mark.slow
def test_network_host_listens_as_launchpad_does(dataset, tmp_path):
  ports, listening, connectable, _ = _ports_while_running(
      dataset, str(tmp_path / 'work'), '--network=host')
  assert listening and connectable  # the old, exposed behaviour
  assert listening <= ports


def test_mode_is_read_from_the_command_line():
  assert netns.requested_mode(['x']) == 'auto'
  assert netns.requested_mode(['x', '--network=host']) == 'host'
  assert netns.requested_mode(['x', '--network', 'private', '--a=1']) == (
      'private')


def _without_unshare(tmp_path):
  # A PATH with `sh` and friends but no `unshare`: isolation is impossible.
  bin_dir = tmp_path / 'bin'
  bin_dir.mkdir()
  for tool in ('sh', 'ip', 'ss'):
    found = subprocess.run(['sh', '-c', f'command -v {tool}'],
                           capture_output=True, text=True).stdout.strip()
    if found:
      os.symlink(found, bin_dir / tool)
  return dict(os.environ, PATH=str(bin_dir))


def test_private_refuses_when_isolation_is_impossible(tmp_path):
  proc = subprocess.run(
      [sys.executable, '-m', 'launch.sweep', '--network=private',
       f'--workdir={tmp_path}/w'], cwd=_ROOT, env=_without_unshare(tmp_path),
      capture_output=True, text=True, timeout=120)
  assert proc.returncode == 2
  (line,) = proc.stderr.strip().splitlines()
  assert line.startswith('error: --network=private cannot be honoured: '
                         "'unshare' is not installed"), line
  assert not (tmp_path / 'w').exists()


def test_auto_goes_on_exposed_with_one_sentence(tmp_path):
  proc = subprocess.run(
      [sys.executable, '-m', 'launch.sweep', '--grid=nope',
       f'--workdir={tmp_path}/w'], cwd=_ROOT, env=_without_unshare(tmp_path),
      capture_output=True, text=True, timeout=120)
  lines = proc.stderr.strip().splitlines()
  assert lines[0].startswith('ohs-sweep: this run is exposed to the network')
  assert "'unshare' is not installed" in lines[0]
  assert proc.returncode == 2 and 'neither a built-in grid' in lines[-1]


def test_a_bad_network_value_is_one_sentence(tmp_path):
  proc = subprocess.run(
      [sys.executable, '-m', 'launch.sweep', '--network=wide'], cwd=_ROOT,
      capture_output=True, text=True, timeout=120)
  assert proc.returncode == 2
  (line,) = proc.stderr.strip().splitlines()
  assert 'wide' in line and 'auto, private, host' in line
