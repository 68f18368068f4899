#!/bin/sh
# Make the slim companion image's whole file system in $1 (run inside the build stage that has the
# Debian base and the companion's /opt/ibvs): the Python interpreter and its standard library, the
# shared libraries that it and every extension module load (found by ldd), /opt/ibvs without what
# the daemon never runs, a user and a /tmp. No shell, no package manager: a runtime, like a
# distroless image. Prints its size.
set -eu
root="$1"
venv=/opt/ibvs
site="$(echo $venv/lib/python3*/site-packages)"
home="$(sed -n 's/^home *= *//p' $venv/pyvenv.cfg)"  # the venv's python3 links there: /usr/bin (Debian), /usr/local/bin (python:*)
python="$(readlink -f "$home/python3")"
stdlib="$(dirname "$(python3 -c 'import os; print(os.__file__)')")"

# the venv: the daemon and ibvs-camera only
$venv/bin/python3 -m pip uninstall -q -y pip setuptools 2>/dev/null || true
rm -rf "$site"/ibvs_sitl "$site"/sitl_plant $venv/bin/ibvs-sitl $venv/bin/sitl-plant $venv/bin/pip* $venv/bin/activate*
rm -rf "$site"/numpy/tests "$site"/numpy/*/tests "$site"/numpy/*/*/tests
# pymavlink: the MAVLink 2 modules it loads (its import takes the 'all' dialect, the daemon 'common')
rm -rf "$site"/pymavlink/dialects/v10 "$site"/pymavlink/generator/C "$site"/pymavlink/generator/CPP11 \
       "$site"/pymavlink/generator/CS "$site"/pymavlink/generator/java "$site"/pymavlink/generator/swift \
       "$site"/pymavlink/tools "$site"/pymavlink/dfindexer
find "$site"/pymavlink/dialects/v20 -type f ! -name __init__.py ! -name all.py ! -name common.py -delete
find $venv -name __pycache__ -prune -exec rm -rf {} +
$venv/bin/python3 -m compileall -q -j 0 $venv "$stdlib" >/dev/null  # no user can write them at run time

mkdir -p "$root"/usr/bin "$root"/tmp "$root"/runs "$root"/home/ibvs "$root"/etc "$root"/opt
for dir in lib lib64 bin sbin; do  # merged /usr: the same links as the base
    if [ -L /$dir ]; then mkdir -p "$root/$(readlink /$dir)" && ln -s "$(readlink /$dir)" "$root"/$dir; fi
done
cp -a $venv "$root"/opt/
mkdir -p "$root$home" "$root$(dirname "$python")"
cp -L "$python" "$root$python"
if [ "$home/python3" != "$python" ]; then ln -sf "$python" "$root$home/python3"; fi
tar -C / -c --exclude=ensurepip --exclude=idlelib --exclude=lib2to3 --exclude=pydoc_data --exclude=tkinter \
    --exclude=turtledemo --exclude=test --exclude=distutils "${stdlib#/}" | tar -C "$root" -x
# every shared library that the interpreter and the extension modules need, and the loader
{ echo "$python"; find "$venv" "$stdlib/lib-dynload" -type f -name '*.so*'; } \
    | xargs ldd 2>/dev/null | awk '/=> \//{print $3} /^[[:space:]]*\/lib/{print $1}' | sort -u \
    | while read -r lib; do mkdir -p "$root$(dirname "$lib")"; cp -L "$lib" "$root$lib"; done
cp -a /etc/nsswitch.conf /etc/ld.so.conf "$root"/etc/ 2>/dev/null || true
printf 'root:x:0:0:root:/root:/usr/sbin/nologin\nibvs:x:1000:1000::/home/ibvs:/usr/sbin/nologin\n' > "$root"/etc/passwd
printf 'root:x:0:\nibvs:x:1000:\n' > "$root"/etc/group
chmod 1777 "$root"/tmp && chown 1000:1000 "$root"/runs "$root"/home/ibvs
du -sm "$root" | awk '{print "slim-root.sh: " $1 " MB"}'
