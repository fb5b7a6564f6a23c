"""The reference for the shim's perception cost: the least a Python process
can do to carry NAOqi's perception to the daemon.

It does the shim's polling and forwarding and nothing else: subscribes the
same extractors and ALMemory events, forwards every event as it comes, and
reads PeopleList plus the same seven per-person keys with one getListData
ten times a second, forwarding every value it reads. Each message is the
shim's `event` map packed with msgpack and pushed on a ZeroMQ PUSH socket
straight from the thread that got it (one lock around the socket): no
queue, no wake-up pipe, no checks of what NAOqi sent, no change detection,
no commands, no heartbeats, no reconnection.

    python reference_forwarder.py --qi-url tcp://127.0.0.1:PORT --events ipc:///tmp/x.sock [--name N]
    python reference_forwarder.py --sink ipc:///tmp/x.sock --count FILE

`--sink` is the other end: a PULL socket bound at the endpoint that counts
what arrives and writes the count to FILE when it gets SIGTERM.
The robot-cost figures of tests/naoqi_e2e.rs run this beside the shim, on
the same fake Pepper, and measure both processes the same way.
"""

import argparse
import signal
import threading
import time

import msgpack
import zmq

EXTRACTORS = ["ALPeoplePerception", "ALGazeAnalysis", "ALFaceCharacteristics", "ALFaceDetection"]
EVENT_KEYS = [
    "FaceDetected", "WordRecognized", "PeoplePerception/JustArrived", "PeoplePerception/JustLeft",
    "GazeAnalysis/PersonStartsLookingAtRobot", "GazeAnalysis/PersonStopsLookingAtRobot",
    "FaceCharacteristics/PersonSmiling", "SarAdapt/Personality", "SarAdapt/Profile", "SarAdapt/Start",
]
LEAVES = ["GazeDirection", "IsLookingAtRobot", "LookingAtRobotScore", "HeadAngles", "SmileProperties",
          "IsFaceDetected", "IsVisible"]


def sink(endpoint, count_path):
    ctx = zmq.Context()
    pull = ctx.socket(zmq.PULL)
    pull.bind(endpoint)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    n = 0
    while not stop.is_set():
        if pull.poll(200):
            while True:
                try:
                    pull.recv(zmq.NOBLOCK)
                    n += 1
                except zmq.Again:
                    break
    with open(count_path, "w") as fh:
        fh.write("%d\n" % n)


def forward(opts):
    import qi

    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.setsockopt(zmq.LINGER, 0)
    push.connect(opts.events)
    lock = threading.Lock()

    def send(key, value):
        data = msgpack.packb({"type": "event", "key": key, "value": value, "ts": time.time()},
                             use_bin_type=True)
        with lock:
            push.send(data)

    s = qi.Session()
    s.connect(opts.qi_url)
    mem = s.service("ALMemory")
    for ext in EXTRACTORS:
        s.service(ext).subscribe(opts.name)
    subs = []
    for key in EVENT_KEYS:
        sub = mem.subscriber(key)
        sub.signal.connect(lambda v, key=key: send(key, v))
        subs.append(sub)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    people = []
    next_t = time.monotonic()
    while not stop.is_set():
        keys = ["PeoplePerception/PeopleList"] + [
            "PeoplePerception/Person/%d/%s" % (p, leaf) for p in people for leaf in LEAVES]
        values = mem.getListData(keys)
        for key, value in zip(keys, values):
            if value is not None:
                send(key, value)
        if isinstance(values[0], list):
            people = [p for p in values[0] if isinstance(p, int)][:8]
        next_t += 0.1
        stop.wait(max(0.0, next_t - time.monotonic()))
    for ext in EXTRACTORS:
        s.service(ext).unsubscribe(opts.name)
    s.close()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--qi-url")
    p.add_argument("--events")
    p.add_argument("--name", default="sar_reference")
    p.add_argument("--sink")
    p.add_argument("--count")
    opts = p.parse_args()
    if opts.sink:
        sink(opts.sink, opts.count)
    else:
        forward(opts)


if __name__ == "__main__":
    main()
