# shellcheck shell=bash
# Environment for running koopman_nav from this checkout. Sourced (not executed) by
# scripts/test and scripts/demo after scripts/setup; also usable interactively:
#     source scripts/env.sh
#
# DDS stays on loopback: Fast DDS discovery is limited to this host, and each process gets its
# own ROS domain so parallel runs (tests, demos, other users) do not see each other's topics.

_koopman_nav_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"

# Mandatory here: never discover or multicast beyond the loopback interface.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# One domain per process unless the caller chose one. Fast DDS derives its UDP ports from the
# domain id, which must stay within 0..101 with the default port layout; $$ % 90 + 10 is 10..99.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}"
export PYTHONUNBUFFERED=1

if [[ ! -f "$_koopman_nav_root/.venv/bin/activate" ]]; then
  echo "scripts/env.sh: $_koopman_nav_root/.venv is missing; run scripts/setup first" >&2
  unset _koopman_nav_root
  return 1
fi
VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_koopman_nav_root/.venv/bin/activate"
unset _koopman_nav_root
