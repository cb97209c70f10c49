#!/usr/bin/env bash
# Install, switch, roll back or inspect kobot-agent releases on one robot (run as root).
#
#   install.sh install --wheel W [--config C] [--key K] [--unit U] [--link-port N] [--replace-config]
#   install.sh rollback         swap the current and the previous release
#   install.sh restore-config   put config.yaml.prev back (undoes --replace-config)
#   install.sh status           current, previous, releases, free_kb, config
#
# Layout: $KOBOT_PREFIX/releases/<version>/ is a venv with system site packages (so apt's
# python3-picamera2 is visible) holding the wheel; $KOBOT_PREFIX/current and previous are
# relative symlinks, each switched atomically (a temporary symlink renamed over it with mv -T).
# Only the current and the previous release are kept.  $KOBOT_ETC/config.yaml is never
# overwritten unless --replace-config is given (the old one is kept as config.yaml.prev); a
# differing new config is left beside it as config.yaml.new.  Running install twice with the
# same inputs changes nothing.  Without --config a fresh robot gets the agent's defaults with
# hal.backend: kobot (it then refuses to start until calibrated: never a silent simulator).  The
# unit is rendered for this prefix, etc dir, service user and link port (--link-port, default the
# unit's); paths and the user name are restricted to characters that neither sed nor systemd
# reads specially.  Results go to stdout as key=value lines (read by deploy/fleet); progress and
# errors go to stderr.
#
# Every absolute location can be overridden, so tests can install into a temporary prefix:
#   KOBOT_PREFIX    /opt/kobot-agent      KOBOT_ETC       /etc/kobot-agent
#   KOBOT_UNIT_DIR  /etc/systemd/system   KOBOT_USER      kobot (created with dialout, video)
#   KOBOT_SKIP_USER=1   neither create the user nor chown (and do not require root)
#   KOBOT_SYSTEMCTL     systemctl ("true" on a machine without systemd)
#   KOBOT_PYTHON        python3 (creates the venvs)
#   KOBOT_PIP_ARGS      extra `pip install` words, e.g. "--no-deps --no-index" in tests
set -euo pipefail
umask 022

PREFIX=${KOBOT_PREFIX:-/opt/kobot-agent}
ETC=${KOBOT_ETC:-/etc/kobot-agent}
UNIT_DIR=${KOBOT_UNIT_DIR:-/etc/systemd/system}
SERVICE_USER=${KOBOT_USER:-kobot}
SERVICE_GROUP=$SERVICE_USER # the user's primary group (useradd --user-group); see ensure_user
SKIP_USER=${KOBOT_SKIP_USER:-0}
SYSTEMCTL=${KOBOT_SYSTEMCTL:-systemctl}
PYTHON=${KOBOT_PYTHON:-python3}
PIP_ARGS=${KOBOT_PIP_ARGS:-}
UNIT_NAME=kobot-agent.service

say() { printf 'install.sh: %s\n' "$*" >&2; }
die() {
    say "error: $*"
    exit 1
}
result() { printf '%s=%s\n' "$1" "$2"; }

check_dir_var() { # NAME VALUE: an absolute path the unit file can carry as it is
    case $2 in
    /*) ;;
    *) die "$1=$2: expected an absolute path" ;;
    esac
    # systemd reads % (specifiers), $ (variables), quotes, backslashes and spaces in ExecStart=;
    # sed reads & and |: only plain path characters are allowed
    case $2 in
    *[!A-Za-z0-9._/+@-]*) die "$1=$2: only letters, digits and . _ / + @ - are allowed in this path" ;;
    esac
}

check_user_var() { # a user name useradd, chown and the unit's User= all read the same way
    case $SERVICE_USER in
    "" | [!a-z_]* | *[!a-z0-9_-]*)
        die "KOBOT_USER=$SERVICE_USER: expected a user name like kobot (a-z, 0-9, _ and -)"
        ;;
    esac
    if [ ${#SERVICE_USER} -gt 32 ]; then die "KOBOT_USER=$SERVICE_USER: at most 32 characters"; fi
}

release_of() { # NAME: the version the symlink current/previous points at (empty if none)
    local target
    target=$(readlink "$PREFIX/$1" 2>/dev/null) || return 0
    printf '%s\n' "${target##*/}"
}

switch_link() { # NAME VERSION: point $PREFIX/NAME at releases/VERSION in one rename
    ln -sfn "releases/$2" "$PREFIX/.$1.tmp"
    mv -T "$PREFIX/.$1.tmp" "$PREFIX/$1"
}

install_file() { # SRC DEST MODE [OWNER:GROUP]: copy into DEST's directory, then rename over DEST
    local tmp
    tmp=$(mktemp "$2.XXXXXX")
    cp "$1" "$tmp"
    chmod "$3" "$tmp"
    if [ -n "${4:-}" ]; then chown "$4" "$tmp"; fi
    mv -f "$tmp" "$2"
}

owner() { # USER_PART: "root:kobot" style owner for chown, empty when KOBOT_SKIP_USER=1
    if [ "$SKIP_USER" = 1 ]; then return 0; fi
    printf '%s:%s\n' "$1" "$SERVICE_GROUP"
}

wheel_id() { # WHEEL: sha256 of its RECORD (the content hashes; unlike the zip, stable across rebuilds)
    "$PYTHON" - "$1" <<'EOF'
import hashlib, sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    records = [n for n in z.namelist() if n.endswith(".dist-info/RECORD")]
    if len(records) != 1:
        sys.exit(f"{sys.argv[1]}: not a wheel (no single .dist-info/RECORD)")
    print(hashlib.sha256(z.read(records[0])).hexdigest())
EOF
}

ensure_user() {
    if [ "$SKIP_USER" = 1 ]; then return 0; fi
    local group groups=()
    for group in dialout video; do
        if getent group "$group" >/dev/null; then
            groups+=("$group")
        else
            say "warning: no group $group on this machine; $SERVICE_USER is not added to it"
        fi
    done
    if ! id -u "$SERVICE_USER" >/dev/null 2>&1; then
        useradd --system --user-group --home-dir /nonexistent --no-create-home \
            --shell /usr/sbin/nologin "$SERVICE_USER"
        result user created
    fi
    for group in "${groups[@]}"; do
        if ! id -nG "$SERVICE_USER" | tr ' ' '\n' | grep -qx "$group"; then
            usermod -a -G "$group" "$SERVICE_USER"
        fi
    done
    SERVICE_GROUP=$(id -gn "$SERVICE_USER") # an existing user keeps its own primary group
    case $SERVICE_GROUP in
    "" | *[!A-Za-z0-9_.-]*) die "$SERVICE_USER's primary group $SERVICE_GROUP: not a name the unit can carry" ;;
    esac
}

install_release() { # the venv releases/$VERSION with the wheel in it, unless already there
    local dir=$PREFIX/releases/$VERSION id
    id=$(wheel_id "$WHEEL")
    if [ -f "$dir/.kobot-release" ]; then
        if [ "$(cat "$dir/.kobot-release")" = "$id" ]; then
            result installed no
            return 0
        fi
        if [ "$(release_of current)" = "$VERSION" ]; then
            die "release $VERSION is current but was built from a different wheel; bump the version"
        fi
        say "release $VERSION: replacing a different build (it is not current)"
    fi
    # No marker: a half-made venv from an interrupted run (venvs cannot be moved, so they
    # are built in place and only the marker, written last, says the release is complete).
    rm -rf "$dir"
    mkdir -p "$PREFIX/releases"
    say "creating release $VERSION in $dir"
    # No pip of its own when the system has one (python3-pip): quicker, and one copy less on
    # the SD card; the system pip installs into whichever venv runs it.
    "$PYTHON" -m venv --system-site-packages --without-pip "$dir" >&2
    if ! "$dir/bin/python" -m pip --version >/dev/null 2>&1; then
        "$dir/bin/python" -m ensurepip --default-pip >&2
    fi
    # shellcheck disable=SC2086  # KOBOT_PIP_ARGS is a list of words
    "$dir/bin/python" -m pip install --disable-pip-version-check --no-input -q $PIP_ARGS "$WHEEL" >&2
    printf '%s\n' "$id" >"$dir/.kobot-release.tmp"
    mv -f "$dir/.kobot-release.tmp" "$dir/.kobot-release"
    result installed yes
}

switch_release() { # current -> $VERSION, previous -> the old current
    local old
    old=$(release_of current)
    if [ "$old" = "$VERSION" ]; then return 0; fi
    if [ -n "$old" ]; then switch_link previous "$old"; fi
    switch_link current "$VERSION"
    say "current release: $VERSION (previous: ${old:-none})"
    result switched_from "${old:-none}"
}

prune_releases() { # keep only the current and the previous release
    local cur prev dir
    cur=$(release_of current)
    prev=$(release_of previous)
    for dir in "$PREFIX"/releases/*/; do
        [ -d "$dir" ] || continue
        dir=${dir%/}
        case ${dir##*/} in
        "$cur" | "$prev") ;;
        *)
            say "removing old release ${dir##*/}"
            rm -rf "$dir"
            ;;
        esac
    done
}

install_config() {
    local dest=$ETC/config.yaml src=$CONFIG cfg_owner
    cfg_owner=$(owner root)
    mkdir -p "$ETC"
    if [ -z "$src" ]; then
        if [ -e "$dest" ]; then
            result config unchanged
            return 0
        fi
        src=$(mktemp)
        "$PREFIX/current/bin/kobot-agent" --print-default-config --hal kobot >"$src"
    fi
    if [ ! -e "$dest" ]; then
        install_file "$src" "$dest" 0640 "$cfg_owner"
        result config installed
    elif cmp -s "$src" "$dest"; then
        result config unchanged
    elif [ "$REPLACE_CONFIG" = 1 ]; then
        install_file "$dest" "$dest.prev" 0640 "$cfg_owner"
        install_file "$src" "$dest" 0640 "$cfg_owner"
        say "replaced $dest (the old one is $dest.prev)"
        result config replaced
    else
        if ! cmp -s "$src" "$dest.new"; then install_file "$src" "$dest.new" 0640 "$cfg_owner"; fi
        say "kept $dest, which differs from the new config: see $dest.new (--replace-config installs it)"
        result config kept
    fi
    if [ -z "$CONFIG" ]; then rm -f "$src"; fi
}

install_key() { # the fleet key: the agent refuses it unless only its owner can read it
    if [ -z "$KEY" ]; then
        result key none
    elif [ -f "$ETC/fleet.key" ] && cmp -s "$KEY" "$ETC/fleet.key"; then
        result key unchanged
    else
        local key_owner=
        if [ "$SKIP_USER" != 1 ]; then key_owner=$SERVICE_USER:$SERVICE_GROUP; fi
        install_file "$KEY" "$ETC/fleet.key" 0600 "$key_owner"
        result key installed
    fi
}

install_unit() { # the unit for this prefix, etc dir, user and link port; enabled
    local dest=$UNIT_DIR/$UNIT_NAME rendered
    [ -f "$UNIT" ] || die "no unit file $UNIT (--unit FILE)"
    rendered=$(mktemp)
    # Every value substituted here passed check_dir_var / check_user_var / the port check.  The two
    # paths go through placeholders (% is not allowed in them), so a prefix that itself contains
    # /etc/kobot-agent/ is not rewritten a second time by the etc substitution.
    local edits=(-e "s|/opt/kobot-agent/|%%KOBOT_PREFIX%%/|g" -e "s|/etc/kobot-agent/|%%KOBOT_ETC%%/|g")
    edits+=(-e "s|%%KOBOT_PREFIX%%|$PREFIX|g" -e "s|%%KOBOT_ETC%%|$ETC|g")
    edits+=(-e "s|^User=kobot\$|User=$SERVICE_USER|" -e "s|^Group=kobot\$|Group=$SERVICE_GROUP|")
    if [ -n "$LINK_PORT" ]; then
        edits+=(-e "s|^SocketBindAllow=udp:[0-9]*\$|SocketBindAllow=udp:$LINK_PORT|")
    fi
    sed "${edits[@]}" "$UNIT" >"$rendered"
    if [ "$(grep -c -e "^User=$SERVICE_USER\$" -e "^Group=$SERVICE_GROUP\$" "$rendered")" != 2 ]; then
        rm -f "$rendered"
        die "$UNIT: no User=kobot and Group=kobot lines to render for $SERVICE_USER"
    fi
    local exec_start
    exec_start=$(sed -n 's/^ExecStart=\([^ ]*\).*/\1/p' "$rendered")
    if [ -z "$exec_start" ] || [ ! -x "$exec_start" ]; then
        rm -f "$rendered"
        die "the unit's ExecStart names ${exec_start:-nothing}, which is not an executable here (--unit $UNIT)"
    fi
    if cmp -s "$rendered" "$dest"; then
        result unit unchanged
    else
        mkdir -p "$UNIT_DIR"
        install_file "$rendered" "$dest" 0644
        "$SYSTEMCTL" daemon-reload
        result unit installed
    fi
    rm -f "$rendered"
    if ! "$SYSTEMCTL" is-enabled --quiet "$UNIT_NAME" 2>/dev/null; then
        "$SYSTEMCTL" enable --quiet "$UNIT_NAME" >&2
    fi
}

do_install() {
    [ -n "$WHEEL" ] || die "install: --wheel FILE is required"
    [ -f "$WHEEL" ] || die "no wheel $WHEEL"
    local base=${WHEEL##*/} rest
    rest=${base#*-}
    VERSION=${rest%%-*}
    case $base in
    kobot_agent-*.whl) ;;
    *) die "$base: expected a kobot_agent-<version>-...whl wheel" ;;
    esac
    case $VERSION in
    "" | *[!A-Za-z0-9.+!_]*) die "$base: cannot read a version from the file name" ;;
    esac
    for f in "$CONFIG" "$KEY"; do
        if [ -n "$f" ] && [ ! -f "$f" ]; then die "no file $f"; fi
    done
    ensure_user
    install_release
    switch_release
    prune_releases
    install_config
    install_key
    install_unit
    result release "$VERSION"
}

do_rollback() {
    local cur prev
    cur=$(release_of current)
    prev=$(release_of previous)
    if [ -z "$prev" ] || [ ! -f "$PREFIX/releases/$prev/.kobot-release" ]; then
        die "no previous release to roll back to (current: ${cur:-none})"
    fi
    switch_link current "$prev"
    if [ -n "$cur" ]; then switch_link previous "$cur"; fi
    say "rolled back: current release $prev (previous: ${cur:-none})"
    result switched_from "${cur:-none}"
    result release "$prev"
}

do_restore_config() {
    [ -f "$ETC/config.yaml.prev" ] || die "no $ETC/config.yaml.prev to restore"
    mv -f "$ETC/config.yaml.prev" "$ETC/config.yaml"
    result config restored
}

do_status() {
    local dir=$PREFIX releases=() rel
    while [ ! -d "$dir" ]; do dir=$(dirname "$dir"); done
    for rel in "$PREFIX"/releases/*/.kobot-release; do
        if [ -f "$rel" ]; then
            rel=${rel%/.kobot-release}
            releases+=("${rel##*/}")
        fi
    done
    result current "$(release_of current)"
    result previous "$(release_of previous)"
    result releases "$(
        IFS=,
        printf '%s' "${releases[*]}"
    )"
    result free_kb "$(df -Pk "$dir" | awk 'NR == 2 { print $4 }')"
    if [ -f "$ETC/config.yaml" ]; then result config present; else result config absent; fi
}

main() {
    local command=${1:-}
    [ $# -eq 0 ] || shift
    WHEEL='' CONFIG='' KEY='' REPLACE_CONFIG=0 LINK_PORT=''
    UNIT=$(dirname "$0")/$UNIT_NAME
    while [ $# -gt 0 ]; do
        case $1 in
        --wheel | --config | --key | --unit | --link-port)
            [ $# -ge 2 ] || die "$1 needs a value"
            case $1 in
            --wheel) WHEEL=$2 ;;
            --config) CONFIG=$2 ;;
            --key) KEY=$2 ;;
            --unit) UNIT=$2 ;;
            --link-port) LINK_PORT=$2 ;;
            esac
            shift 2
            ;;
        --replace-config)
            REPLACE_CONFIG=1
            shift
            ;;
        *) die "unknown argument $1" ;;
        esac
    done
    check_dir_var KOBOT_PREFIX "$PREFIX"
    check_dir_var KOBOT_ETC "$ETC"
    check_dir_var KOBOT_UNIT_DIR "$UNIT_DIR"
    check_user_var
    case $LINK_PORT in
    "") ;;
    *[!0-9]* | 0* | ??????*) die "--link-port $LINK_PORT: expected a port 1..65535" ;;
    *) if [ "$LINK_PORT" -gt 65535 ]; then die "--link-port $LINK_PORT: expected a port 1..65535"; fi ;;
    esac
    if [ "$command" != status ] && [ "$SKIP_USER" != 1 ] && [ "$(id -u)" != 0 ]; then
        die "run as root (or set KOBOT_SKIP_USER=1 for a test prefix)"
    fi
    case $command in
    install) do_install ;;
    rollback) do_rollback ;;
    restore-config) do_restore_config ;;
    status) do_status ;;
    *) die "usage: install.sh install|rollback|restore-config|status [options] (see the header)" ;;
    esac
}

main "$@"
