# Sourced by bench's scripts after their `set` line, with USAGE set to their arguments' synopsis:
# `--help` prints "usage: bash SCRIPT USAGE" and the script's header comment (its lines 2 to `set`).
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then
  echo "usage: bash $0 $USAGE"
  sed -n '2,/^set /p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
  exit 0
fi
