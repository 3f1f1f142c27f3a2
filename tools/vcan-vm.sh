#!/usr/bin/env bash
# Run a command where real SocketCAN exists: boot Debian's stock kernel under qemu
# (software emulation), bring up vcan0, vcan1 and vcan2, and run the command in a chroot of the
# host root (read-only) with the current directory shared writable.
# The recipe and its measured costs: shared/notes/vcan-vm.md.
set -euo pipefail

usage() {
    cat <<'EOF'
usage: tools/vcan-vm.sh [--setup-only] -- COMMAND [ARGS...]

Runs COMMAND inside a small qemu VM whose Linux kernel has SocketCAN, with vcan0, vcan1
and vcan2 up. The host's root is visible read-only, the current directory read-write (at the
same path), and COMMAND starts there with the host's environment, TMPDIR=/run/tmp
(a tmpfs) and no stdin. The guest console streams to stdout; the exit status is
COMMAND's.

  --setup-only   only install/cache what the VM needs (qemu, busybox-static, can-utils, kernel)
  -h, --help     show this help

Environment:
  WSAN_VCAN_CACHE    cache dir (default ${XDG_CACHE_HOME:-$HOME/.cache}/wsan-vcan-vm)
  WSAN_VCAN_TIMEOUT  seconds before the VM is killed (default 900)
  WSAN_VCAN_MEM      guest memory in MiB (default 1024)
  WSAN_VCAN_SMP      guest CPUs (default 2)
  WSAN_VCAN_DEBUG    1: show the full kernel log on the console
EOF
}

die() { echo "vcan-vm: error: $*" >&2; exit 2; }
say() { echo "vcan-vm: $*" >&2; }

CACHE=${WSAN_VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/wsan-vcan-vm}
TIMEOUT=${WSAN_VCAN_TIMEOUT:-900}
MEM=${WSAN_VCAN_MEM:-1024}
SMP=${WSAN_VCAN_SMP:-2}
KARGS="console=ttyS0 panic=-1"
[ "${WSAN_VCAN_DEBUG:-0}" = 1 ] || KARGS+=" quiet loglevel=3"
PKGS=(qemu-system-x86 busybox-static can-utils)  # can-utils: canplayer, canbusload in the VM
# Loaded in this order (Debian ships no modules.dep for a bare copy of the modules).
MODULES=(virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev virtio_pci
         netfs fscache 9pnet 9pnet_virtio 9p can can-raw can-dev vcan)

# ---------------------------------------------------------------- guest /init
# PID 1 inside the VM (busybox sh). Shares: hostroot (ro), work (rw), ctl (rw, per run).
read -r -d '' GUEST_INIT <<'EOF' || true
#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mkdir -p /proc /sys /dev /host /ctl
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
mount -t proc proc /proc
mount -t sysfs sysfs /sys
fail() { echo "vcan-vm init: $*"; poweroff -f; sleep 5; exit 1; }

for m in $(cat /modules.list); do
    insmod "/lib/modules/$m.ko" || fail "insmod $m failed"
done
ip link set up dev lo
for i in 0 1 2; do
    ip link add dev "vcan$i" type vcan && ip link set up dev "vcan$i" \
        || fail "cannot create vcan$i"
done

# The host root is cached (cache=loose: Python starts ~2x faster); the working dir is not,
# so it stays coherent with the host.
o=trans=virtio,version=9p2000.L,msize=512000
mount -t 9p -o "$o" ctl /ctl || fail "cannot mount the control share"
mount -t 9p -o "$o,ro,cache=loose" hostroot /host || fail "cannot mount the host root"
IFS= read -r workdir </ctl/workdir
mount -t 9p -o "$o" work "/host$workdir" || fail "cannot mount $workdir"
mkdir -p /dev/shm && mount -t tmpfs -o mode=1777 tmpfs /dev/shm
for d in proc sys dev; do mount -o rbind "/$d" "/host/$d" || fail "cannot bind /$d"; done
mount -t tmpfs -o mode=755 tmpfs /host/run || fail "cannot mount /run"
mkdir -p -m 1777 /host/run/tmp
mkdir -p /host/run/vcan-vm && mount -o bind /ctl /host/run/vcan-vm

chroot /host /bin/bash /run/vcan-vm/cmd.sh </dev/null
echo "$?" >/ctl/status
sync
# Hide the kernel's "reboot: Power down" line unless the full log was asked for.
grep -qw quiet /proc/cmdline && echo 0 >/proc/sys/kernel/printk
poweroff -f
EOF

# ---------------------------------------------------------------- setup
as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"
    elif command -v sudo >/dev/null; then sudo "$@"
    else die "need root or sudo to run: $*"
    fi
}

apt_updated=0
apt_update() {
    [ "$apt_updated" -eq 1 ] && return 0
    say "apt-get update"
    as_root apt-get -q update >&2 || die "apt-get update failed"
    apt_updated=1
}

# shellcheck disable=SC2016  # ${db:...} is dpkg-query's, not the shell's
installed() { [ "$(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null)" = installed ]; }

install_packages() {
    local missing=() p
    for p in "${PKGS[@]}"; do installed "$p" || missing+=("$p"); done
    [ "${#missing[@]}" -eq 0 ] && return 0
    command -v apt-get >/dev/null || die "missing ${missing[*]} and no apt-get to install them"
    apt_update
    say "installing ${missing[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive \
        apt-get -q -y install --no-install-recommends "${missing[@]}" >&2 \
        || die "apt-get install ${missing[*]} failed"
}

# The versioned kernel package that linux-image-amd64 currently points at.
kernel_package() {
    apt-cache depends linux-image-amd64 2>/dev/null \
        | awk '$1 == "Depends:" && $2 ~ /^linux-image-/ { print $2; exit }' || true
}

# First byte offset of an xz stream in a file (empty if none).
xz_offset() { LC_ALL=C grep -obUaP '\xfd7zXZ\x00' "$1" | head -n 1 | cut -d: -f1 || true; }

is_elf() { [ "$(head -c 4 "$1" | od -An -tx1 | tr -d ' \n')" = 7f454c46 ]; }

# Download the kernel package; keep only vmlinux and the needed modules in $CACHE/kernel.
fetch_kernel() {
    [ -f "$CACHE/kernel/ok" ] && return 0
    local pkg tmp deb vmlinuz off ver kdir m f
    pkg=$(kernel_package)
    if [ -z "$pkg" ]; then apt_update; pkg=$(kernel_package); fi
    [ -n "$pkg" ] || die "apt-cache depends linux-image-amd64 names no kernel package"
    tmp="$CACHE/tmp.$$"
    rm -rf "$tmp" "$CACHE/kernel.new"
    mkdir -p "$tmp/x" "$CACHE/kernel.new/modules"
    # As root, apt's _apt sandbox user could not write into this dir: don't drop to it.
    local dl=(apt-get -q download)
    [ "$(id -u)" -ne 0 ] || dl=(apt-get -q -o APT::Sandbox::User=root download)
    say "downloading $pkg"
    if ! (cd "$tmp" && "${dl[@]}" "$pkg" >&2); then
        apt_update
        (cd "$tmp" && "${dl[@]}" "$pkg" >&2) || die "apt-get download $pkg failed"
    fi
    deb=$(echo "$tmp"/*.deb)
    dpkg -x "$deb" "$tmp/x" || die "dpkg -x $deb failed"
    rm -f "$deb"

    # vmlinuz -> uncompressed vmlinux (saves seconds of decompression under emulation).
    vmlinuz=$(echo "$tmp"/x/boot/vmlinuz-*)
    [ -f "$vmlinuz" ] || die "no /boot/vmlinuz-* in $pkg"
    off=$(xz_offset "$vmlinuz")
    if [ -n "$off" ]; then
        tail -c "+$((off + 1))" "$vmlinuz" | xz -dcq >"$CACHE/kernel.new/vmlinux" 2>/dev/null || true
    fi
    if [ -z "$off" ] || ! is_elf "$CACHE/kernel.new/vmlinux"; then
        say "cannot extract vmlinux; booting the compressed kernel"
        cp "$vmlinuz" "$CACHE/kernel.new/vmlinux"
    fi

    # Modules, in load order; those built into the kernel are skipped.
    ver=$(basename "$(echo "$tmp"/x/lib/modules/*)")
    kdir="$tmp/x/lib/modules/$ver"
    : >"$CACHE/kernel.new/modules.list"
    for m in "${MODULES[@]}"; do
        f=$(find "$kdir/kernel" -name "$m.ko" -o -name "$m.ko.xz" -o -name "$m.ko.zst" | head -n 1)
        if [ -z "$f" ]; then
            grep -q "/$m.ko\$" "$kdir/modules.builtin" 2>/dev/null && continue
            die "module $m not found in $pkg"
        fi
        case $f in
            *.xz) xz -dc "$f" ;;
            *.zst) zstd -dcq "$f" ;;
            *) cat "$f" ;;
        esac >"$CACHE/kernel.new/modules/$m.ko"
        echo "$m" >>"$CACHE/kernel.new/modules.list"
    done
    echo "$pkg $ver" >"$CACHE/kernel.new/ok"
    rm -rf "$tmp" "$CACHE/kernel"
    mv "$CACHE/kernel.new" "$CACHE/kernel"
}

# Build $CACHE/initramfs.gz (busybox + /init + modules) unless it is up to date.
build_initramfs() {
    local bb=/bin/busybox stamp stage
    [ -x "$bb" ] || die "no $bb (from busybox-static)"
    stamp=$({ printf '%s\n' "$GUEST_INIT"; cat "$CACHE/kernel/ok"; sha256sum "$bb"; } | sha256sum)
    [ -f "$CACHE/initramfs.gz" ] && [ "$(cat "$CACHE/initramfs.stamp" 2>/dev/null)" = "$stamp" ] \
        && return 0
    say "building the initramfs"
    stage="$CACHE/initramfs.$$"
    rm -rf "$stage"
    mkdir -p "$stage/bin" "$stage/lib/modules"
    cp "$bb" "$stage/bin/busybox"
    printf '%s\n' "$GUEST_INIT" >"$stage/init"
    chmod 755 "$stage/init"
    cp "$CACHE/kernel/modules.list" "$stage/"
    cp "$CACHE"/kernel/modules/*.ko "$stage/lib/modules/"
    (cd "$stage" && find . | LC_ALL=C sort | "$bb" cpio -o -H newc 2>/dev/null) \
        | gzip -9n >"$CACHE/initramfs.gz.new" || die "building the initramfs failed"
    mv "$CACHE/initramfs.gz.new" "$CACHE/initramfs.gz"
    echo "$stamp" >"$CACHE/initramfs.stamp"
    rm -rf "$stage"
}

setup() {
    mkdir -p "$CACHE" || die "cannot create the cache dir $CACHE"
    exec 9>"$CACHE/.lock"
    flock 9   # one setup at a time per cache
    install_packages
    fetch_kernel
    build_initramfs
    exec 9>&-
}

# ---------------------------------------------------------------- run
# The command as a bash script: the host's environment, then cd, then exec (quoting kept).
write_cmd_script() {
    local name
    echo "# generated by tools/vcan-vm.sh"
    for name in $(compgen -e); do
        case $name in
            PWD | OLDPWD | SHLVL | _ | BASH* | SHELLOPTS) continue ;;
            TMPDIR | TMP | TEMP | XDG_RUNTIME_DIR) continue ;;
        esac
        printf 'export %s=%q\n' "$name" "${!name}"
    done
    echo "export TMPDIR=/run/tmp"
    # Our stdout is no terminal (a log, a pipe): keep tools in the guest from colouring.
    [ "$HOST_TTY" -eq 1 ] || echo "export TERM=dumb"
    printf 'cd -- %q || exit 125\n' "$WORKDIR"
    printf 'exec'
    printf ' %q' "$@"
    printf '\n'
}

qemu_pid() { cat "$CTL/qemu.pid" 2>/dev/null || true; }

cleanup() {
    local pid
    pid=$(qemu_pid)
    if [ -n "$pid" ]; then kill "$pid" 2>/dev/null || true; fi
    rm -rf "$CTL"
}

run_vm() {
    local k="$CACHE/kernel" rc status
    WORKDIR=$(pwd -P)
    [ "$WORKDIR" != / ] || die "run it from a project directory, not /"
    case $WORKDIR in
        *$'\n'*) die "the working directory's path has a newline" ;;
        /proc | /proc/* | /sys | /sys/* | /dev | /dev/* | /run | /run/*)
            die "the working directory cannot be under /proc, /sys, /dev or /run (the guest's own)" ;;
    esac
    CTL=$(mktemp -d "${TMPDIR:-/tmp}/vcan-vm.XXXXXX")
    trap cleanup EXIT
    trap 'exit 130' INT
    trap 'exit 143' TERM
    HOST_TTY=0
    [ -t 1 ] && HOST_TTY=1
    echo "$WORKDIR" >"$CTL/workdir"
    write_cmd_script "$@" >"$CTL/cmd.sh"

    say "booting $(cut -d' ' -f1 "$k/ok") (software emulation, timeout ${TIMEOUT}s)"
    # Backgrounded and waited for, so that INT/TERM traps run at once (and kill qemu).
    {
        rc=0
        timeout -k 5 "$TIMEOUT" qemu-system-x86_64 \
            -nodefaults -no-user-config -display none -monitor none -serial stdio -no-reboot \
            -accel tcg,thread=multi -cpu max -m "$MEM" -smp "$SMP" \
            -pidfile "$CTL/qemu.pid" \
            -kernel "$k/vmlinux" -initrd "$CACHE/initramfs.gz" \
            -append "$KARGS" \
            -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap" \
            -virtfs "local,path=${WORKDIR//,/,,},mount_tag=work,security_model=none,multidevs=remap" \
            -virtfs "local,path=${CTL//,/,,},mount_tag=ctl,security_model=none" \
            </dev/null || rc=$?
        echo "$rc" 2>/dev/null >"$CTL/qemu.rc" || true  # CTL is gone if we were killed
    } | stdbuf -o0 tr -d '\r' &
    wait "$!" || true

    rc=$(cat "$CTL/qemu.rc" 2>/dev/null || echo '?')
    status=$(cat "$CTL/status" 2>/dev/null || true)
    if [[ $status =~ ^[0-9]+$ ]]; then
        exit "$status"
    elif [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
        die "the VM timed out after ${TIMEOUT}s (WSAN_VCAN_TIMEOUT) without the command's exit status"
    else
        die "the VM stopped (qemu exit status $rc) without the command's exit status; see the console output above"
    fi
}

# ---------------------------------------------------------------- main
setup_only=0
while [ $# -gt 0 ]; do
    case $1 in
        -h | --help) usage; exit 0 ;;
        --setup-only) setup_only=1; shift ;;
        --) shift; break ;;
        -*) die "unknown option $1 (see --help)" ;;
        *) break ;;
    esac
done
[[ $TIMEOUT =~ ^[1-9][0-9]*$ ]] || die "WSAN_VCAN_TIMEOUT must be a positive number of seconds"
[ "$setup_only" -eq 1 ] || [ $# -gt 0 ] || die "no command given (see --help)"

setup
[ "$setup_only" -eq 1 ] && exit 0
run_vm "$@"
