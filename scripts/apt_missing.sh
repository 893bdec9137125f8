# Sourced by the scripts that need Debian packages: install_missing PKG... installs those of the
# packages that dpkg does not list as installed (sudo unless root); nothing where dpkg is absent.
install_missing() {
  command -v dpkg-query >/dev/null 2>&1 || return 0
  local missing=() p sudo=""
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -gt 0 ] || return 0
  echo "$(basename "$0"): installing ${missing[*]}" >&2
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}
