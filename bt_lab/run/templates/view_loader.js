(function () {
  var data = document.getElementById("bt-lab-commands");
  var manifest = JSON.parse(document.getElementById("bt-lab-manifest").textContent);
  var status = document.getElementById("bt-lab-status");
  var commands = JSON.parse(data.textContent);
  function bytes(b64) {
    var s = atob(b64), out = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  async function inflate(u8) {
    var stream = new Blob([u8]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }
  async function load(viewer) {
    if (manifest.gzip && typeof DecompressionStream === "undefined") {
      status.textContent = "This browser cannot unpack the scene (no DecompressionStream): use a current " +
        "Chrome, Edge, Firefox (113+) or Safari (16.4+).";
      return;
    }
    for (var i = 0; i < commands.length; i++) {
      var u8 = bytes(commands[i]);
      if (manifest.gzip) u8 = await inflate(u8);
      viewer.handle_command_bytearray(u8);
    }
    status.textContent = "";
  }
  function hms(t) {
    var h = Math.floor(t / 3600), m = Math.floor(t % 3600 / 60), s = (t % 60).toFixed(1);
    return h + ":" + (m < 10 ? "0" : "") + m + ":" + (s < 10 ? "0" : "") + s;
  }
  function follow(viewer) {
    var now = document.getElementById("bt-lab-now");
    setInterval(function () {
      var a = viewer.animator;
      if (!a) return;
      var frame = a.time * manifest.fps, current = null;
      for (var i = 0; i < manifest.motions.length; i++) {
        var m = manifest.motions[i];
        if (frame >= m.frame_start - 0.5) current = m;
      }
      if (!current) return;
      var inside = frame <= current.frame_end + 0.5;
      var t = current.run_clock_start_s + Math.min(Math.max(frame - current.frame_start, 0) / manifest.fps,
                                                   current.duration_s);
      now.textContent = "motion " + (current.index + 1) + "/" + manifest.motions.length + ": " +
        current.skill + " " + current.object + "   run clock " + hms(t) + (inside ? "" : "   (waiting)");
    }, 100);
  }
  window.btLabLoad = function (viewer) { follow(viewer); return load(viewer); };
})();
