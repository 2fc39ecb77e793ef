document.getElementById('log-filter').addEventListener('change', function () {
  var v = this.value;
  document.querySelectorAll('#log tbody tr').forEach(function (r) {
    r.style.display = (!v || r.getAttribute('data-filter').split(' ').indexOf(v) >= 0) ? '' : 'none';
  });
});
