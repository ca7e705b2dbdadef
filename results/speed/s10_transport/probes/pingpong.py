"""Wake-up cost on this machine: 1-byte ping-pong over pipes between two processes (2 wake-ups per round trip),
and between two threads of one process (os.read releases the GIL)."""
import os, sys, time, threading
import numpy as np
N = 3000
def stats(name, xs):
    a = np.asarray(xs) * 1e6
    print(f"  {name:<40} p50 {np.percentile(a,50):6.1f}  p90 {np.percentile(a,90):6.1f}  p99 {np.percentile(a,99):6.1f} us per round trip")
r1, w1 = os.pipe(); r2, w2 = os.pipe()
pid = os.fork()  # no zenoh in this process
if pid == 0:
    while True:
        b = os.read(r1, 1)
        if b == b"q": os._exit(0)
        os.write(w2, b)
ts = []
for i in range(N + 200):
    t = time.perf_counter(); os.write(w1, b"x"); os.read(r2, 1); ts.append(time.perf_counter() - t)
os.write(w1, b"q"); os.waitpid(pid, 0)
stats("two processes (pipe)", ts[200:])
r1, w1 = os.pipe(); r2, w2 = os.pipe()
def echo():
    while True:
        b = os.read(r1, 1)
        if b == b"q": return
        os.write(w2, b)
th = threading.Thread(target=echo); th.start()
ts = []
for i in range(N + 200):
    t = time.perf_counter(); os.write(w1, b"x"); os.read(r2, 1); ts.append(time.perf_counter() - t)
os.write(w1, b"q"); th.join()
stats("two threads, one process (pipe, GIL)", ts[200:])
