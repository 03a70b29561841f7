#!/usr/bin/env bash
# Download the wheels that benchmarks/peers/sb3_her_fetch_push.py needs on the offline GPU host
# (Python 3.12, x86-64) beyond what its image has (torch with CUDA, numpy, scipy, matplotlib and
# their requirements: jinja2, setuptools, packaging, pillow) and beyond the MuJoCo wheels that
# ../shared/device/fetch-wheels.sh puts into .whl/ (mujoco, mujoco-core, glfw, pyopengl).
# They go into .whl/peers/ of the current git checkout (ignored by git), a subfolder so that the
# device tool's `pip install --target /tmp/site .whl/*.whl` for vdx does not install them: the
# peer's stack is installed only for the peer (README.md beside this file).
# Every Requires-Dist of these wheels (extras aside) is either listed here or preinstalled there;
# checked with: unzip -p X.whl '*/METADATA' | grep ^Requires-Dist
#   stable-baselines3: gymnasium, numpy, torch, cloudpickle (pandas, matplotlib: extras only)
#   gymnasium: numpy, cloudpickle, typing-extensions>=4.12, farama-notifications
#   gymnasium-robotics: mujoco, numpy, gymnasium, PettingZoo (imported by its env registration),
#     Jinja2, imageio (imported by gymnasium's MuJoCo renderer), setuptools, packaging
#   pettingzoo: numpy, gymnasium; imageio: numpy, pillow
# Usage: bash benchmarks/peers/fetch-wheels.sh
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
exclude=$(git rev-parse --git-path info/exclude)  # a worktree's .git is a file
git check-ignore -q .whl/x.whl || { mkdir -p "$(dirname "$exclude")"; echo '/.whl/' >> "$exclude"; }
mkdir -p .whl/peers
pkgs=(stable-baselines3==2.9.2 gymnasium==1.4.0 gymnasium-robotics==1.4.2
      farama-notifications==0.0.6 cloudpickle==3.1.3 pettingzoo==1.27.0 imageio==2.38.2
      typing-extensions==4.16.0)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
  -d .whl/peers "${pkgs[@]}"
ls -l .whl/peers
du -sh .whl/peers; du -sh .whl
